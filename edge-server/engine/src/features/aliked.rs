//! ALIKED-n16 keypoints on ONNX Runtime, detection included in the graph.
//!
//! `models/aliked_n16.onnx` (see `models/README.md`):
//! - input `image`: f32 `[1, 3, H, W]`, RGB in `[0, 1]` (gray is replicated, as ALIKED does
//!   for one-channel input), `H` and `W` multiples of 32;
//! - outputs, [`ALIKED_TOP_K`] rows ordered by the NMS score of their pixel maximum:
//!   `keypoints` f32 `[K, 2]` sub-pixel `(x, y)` in pixels of the input, `scores` f32 `[K]`
//!   (ALIKED's bilinear keypoint score; 0 marks padding rows when the image has fewer local
//!   maxima), `descriptors` f32 `[K, 128]` (L2-normalised SDDH descriptors).
//!
//! DKD runs in top-k mode (NMS radius 2, border of 2 pixels removed, soft-argmax refinement).

use image::GrayImage;

use super::xfeat::resize_gray;
use super::{Extractor, Features};
use crate::onnx::{output_f32, OnnxModel};
use crate::EngineError;

/// Descriptor length of ALIKED-n16.
pub const ALIKED_DIM: usize = 128;
/// Keypoints the graph always returns; `max_keypoints` above it yields at most this many.
pub const ALIKED_TOP_K: usize = 4096;

/// ALIKED-n16 keypoint extractor.
#[derive(Debug)]
pub struct Aliked {
    model: OnnxModel,
}

impl Aliked {
    /// Model file name inside the models directory.
    pub const MODEL_FILE: &'static str = "aliked_n16.onnx";

    /// Loads `models/aliked_n16.onnx`, checked against `models/SHA256SUMS`.
    pub fn load_default() -> Result<Self, EngineError> {
        Ok(Self::new(OnnxModel::load_default(Self::MODEL_FILE)?))
    }

    /// Wraps an already loaded model.
    pub fn new(model: OnnxModel) -> Self {
        Self { model }
    }
}

impl Extractor for Aliked {
    fn name(&self) -> &'static str {
        "aliked"
    }

    fn model_id(&self) -> &str {
        self.model.sha256()
    }

    fn extract(&self, image: &GrayImage, max_keypoints: usize) -> Result<Features, EngineError> {
        let (w0, h0) = (image.width() as usize, image.height() as usize);
        // multiples of 32 as the network needs, rounded down like XFeat; 64 keeps the DKD
        // border and 3x3 descriptor patches inside the image
        let (w, h) = (w0 / 32 * 32, h0 / 32 * 32);
        if w < 64 || h < 64 {
            return Err(EngineError::Invalid(format!(
                "image {w0}x{h0} is smaller than ALIKED's 64x64 minimum"
            )));
        }
        if max_keypoints == 0 {
            return Ok(Features::empty(ALIKED_DIM));
        }
        let gray = resize_gray(image, w, h);
        let mut rgb = Vec::with_capacity(3 * gray.len());
        for _ in 0..3 {
            rgb.extend_from_slice(&gray);
        }
        let input = ort::value::Tensor::from_array(([1usize, 3, h, w], rgb))?;
        let (kp, sc, de) = self.model.run(ort::inputs!["image" => input], |out| {
            Ok((
                output_f32(out, "keypoints")?,
                output_f32(out, "scores")?,
                output_f32(out, "descriptors")?,
            ))
        })?;
        let k = sc.1.len();
        if kp.1.len() != 2 * k || de.1.len() != ALIKED_DIM * k {
            return Err(EngineError::Runtime(format!(
                "aliked returned shapes {:?}, {:?}, {:?}",
                kp.0, sc.0, de.0
            )));
        }
        let (rw, rh) = (w0 as f32 / w as f32, h0 as f32 / h as f32);
        let mut out = Features::empty(ALIKED_DIM);
        for i in (0..k).filter(|&i| sc.1[i] > 0.0).take(max_keypoints) {
            out.keypoints.push([kp.1[2 * i] * rw, kp.1[2 * i + 1] * rh]);
            out.scores.push(sc.1[i]);
            out.descriptors
                .extend_from_slice(&de.1[i * ALIKED_DIM..(i + 1) * ALIKED_DIM]);
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::features::xfeat::tests::reference_image;
    use crate::onnx::init_runtime;

    #[test]
    fn reference_image_sanity() {
        init_runtime().expect("ONNX Runtime is required (scripts/setup-onnxruntime.sh)");
        let aliked = Aliked::load_default().unwrap();
        let img = reference_image("xfeat_input.png");
        let f = aliked.extract(&img, 1000).unwrap();
        // the 320x256 crop has several thousand local maxima, so the budget is filled
        assert_eq!(f.len(), 1000);
        assert_eq!(f.descriptors.len(), 1000 * ALIKED_DIM);
        for i in 0..f.len() {
            let [x, y] = f.keypoints[i];
            assert!(
                (0.0..320.0).contains(&x) && (0.0..256.0).contains(&y),
                "{x},{y}"
            );
            assert!(f.scores[i] > 0.0 && f.scores[i] <= 1.0);
            let n: f32 = f.descriptor(i).iter().map(|v| v * v).sum();
            assert!((n - 1.0).abs() < 1e-4, "norm {n}");
        }
        assert!(aliked.extract(&GrayImage::new(63, 200), 10).is_err());
    }
}
