//! LightGlue-family learned matchers on ONNX Runtime: LighterGlue for XFeat and LightGlue for
//! ALIKED. Both graphs run all layers (no early stopping or point pruning) and share one I/O:
//!
//! - inputs `kpts0` f32 `[1, M, 2]` and `kpts1` f32 `[1, N, 2]`: keypoints `(x, y)` in pixels of
//!   their images (the graph normalises them as LightGlue does, by the image size);
//!   `desc0` f32 `[1, M, D]`, `desc1` f32 `[1, N, D]`: L2-normalised descriptors
//!   (`D` = 64 for `xfeat_lighterglue.onnx`, 128 for `aliked_lightglue.onnx`);
//!   `size0`, `size1` f32 `[1, 2]`: image `(width, height)` in pixels.
//! - outputs `matches0` i64 `[1, M]`: index into the second set, or -1 (not mutual, or score
//!   at most 0.1); `mscores0` f32 `[1, M]`: match probability.
//!
//! `M` and `N` are dynamic; empty sets never reach the model.

use super::{ImageSize, Match, Matcher};
use crate::features::Features;
use crate::onnx::{output_f32, output_i64, OnnxModel};
use crate::EngineError;

/// Which trained weights.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GlueWeights {
    /// LighterGlue, trained for XFeat's 64-d descriptors.
    Lighterglue,
    /// LightGlue trained for ALIKED's 128-d descriptors.
    Aliked,
}

impl GlueWeights {
    /// Model file inside the models directory.
    pub fn file_name(self) -> &'static str {
        match self {
            Self::Lighterglue => "xfeat_lighterglue.onnx",
            Self::Aliked => "aliked_lightglue.onnx",
        }
    }

    /// Descriptor length the weights expect.
    pub fn dim(self) -> usize {
        match self {
            Self::Lighterglue => 64,
            Self::Aliked => 128,
        }
    }
}

/// A LightGlue-family matcher.
#[derive(Debug)]
pub struct LightGlue {
    model: OnnxModel,
    weights: GlueWeights,
    /// Minimum match probability kept (the models already drop matches at or below 0.1).
    pub min_score: f32,
}

impl LightGlue {
    /// Wraps a loaded model of the given weights.
    pub fn new(model: OnnxModel, weights: GlueWeights) -> Self {
        Self {
            model,
            weights,
            min_score: 0.1,
        }
    }

    /// Loads the model of `weights` from the models directory, checking its SHA-256.
    pub fn load_default(weights: GlueWeights) -> Result<Self, EngineError> {
        Ok(Self::new(
            OnnxModel::load_default(weights.file_name())?,
            weights,
        ))
    }

    /// LighterGlue for XFeat features.
    pub fn load_lighterglue() -> Result<Self, EngineError> {
        Self::load_default(GlueWeights::Lighterglue)
    }

    /// LightGlue for ALIKED features.
    pub fn load_aliked() -> Result<Self, EngineError> {
        Self::load_default(GlueWeights::Aliked)
    }

    /// Model identity (its SHA-256).
    pub fn model_id(&self) -> &str {
        self.model.sha256()
    }

    fn check(&self, f: &Features) -> Result<(), EngineError> {
        let d = self.weights.dim();
        if f.dim != d || f.descriptors.len() != f.len() * d || f.scores.len() != f.len() {
            return Err(EngineError::Invalid(format!(
                "{} expects {d}-d descriptors; got dim {} with {} values for {} keypoints",
                self.name(),
                f.dim,
                f.descriptors.len(),
                f.len()
            )));
        }
        Ok(())
    }
}

fn size_tensor((w, h): ImageSize) -> Result<ort::value::Tensor<f32>, EngineError> {
    if w == 0 || h == 0 {
        return Err(EngineError::Invalid(format!("image size {w}x{h}")));
    }
    Ok(ort::value::Tensor::from_array((
        [1usize, 2],
        vec![w as f32, h as f32],
    ))?)
}

fn keypoints_tensor(f: &Features) -> Result<ort::value::Tensor<f32>, EngineError> {
    let flat: Vec<f32> = f.keypoints.iter().flatten().copied().collect();
    Ok(ort::value::Tensor::from_array((
        [1usize, f.len(), 2],
        flat,
    ))?)
}

fn descriptors_tensor(f: &Features) -> Result<ort::value::Tensor<f32>, EngineError> {
    Ok(ort::value::Tensor::from_array((
        [1usize, f.len(), f.dim],
        f.descriptors.clone(),
    ))?)
}

impl Matcher for LightGlue {
    fn name(&self) -> &'static str {
        match self.weights {
            GlueWeights::Lighterglue => "lighterglue",
            GlueWeights::Aliked => "lightglue",
        }
    }

    fn match_features(
        &self,
        query: &Features,
        query_size: ImageSize,
        train: &Features,
        train_size: ImageSize,
    ) -> Result<Vec<Match>, EngineError> {
        self.check(query)?;
        self.check(train)?;
        if query.is_empty() || train.is_empty() {
            return Ok(Vec::new());
        }
        let inputs = ort::inputs![
            "kpts0" => keypoints_tensor(query)?,
            "kpts1" => keypoints_tensor(train)?,
            "desc0" => descriptors_tensor(query)?,
            "desc1" => descriptors_tensor(train)?,
            "size0" => size_tensor(query_size)?,
            "size1" => size_tensor(train_size)?,
        ];
        let (m0, s0) = self.model.run(inputs, |out| {
            Ok((
                output_i64(out, "matches0")?.1,
                output_f32(out, "mscores0")?.1,
            ))
        })?;
        if m0.len() != query.len() || s0.len() != query.len() {
            return Err(EngineError::Runtime(format!(
                "{} returned {} matches for {} keypoints",
                self.name(),
                m0.len(),
                query.len()
            )));
        }
        Ok(m0
            .iter()
            .zip(&s0)
            .enumerate()
            .filter(|&(_, (&j, &s))| j >= 0 && (j as usize) < train.len() && s > self.min_score)
            .map(|(i, (&j, &s))| Match {
                query: i as u32,
                train: j as u32,
                score: s,
            })
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use std::collections::HashMap;

    use super::*;
    use crate::features::xfeat::tests::{read_f32, reference_dir, reference_features};
    use crate::onnx::init_runtime;

    #[test]
    fn lighterglue_matches_python_reference() {
        init_runtime().expect("ONNX Runtime is required (scripts/setup-onnxruntime.sh)");
        let lg = LightGlue::load_lighterglue().unwrap();
        let a = reference_features("xfeat_input");
        let b = reference_features("xfeat_pair");
        let size = (320, 256);
        let got = lg.match_features(&a, size, &b, size).unwrap();

        let bytes = std::fs::read(reference_dir().join("lighterglue_matches0.i32")).unwrap();
        let m0: Vec<i32> = bytes
            .chunks_exact(4)
            .map(|b| i32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
        let s0 = read_f32("lighterglue_mscores0.f32");
        let want: HashMap<u32, (u32, f32)> = m0
            .iter()
            .zip(&s0)
            .enumerate()
            .filter(|&(_, (&j, &s))| j >= 0 && s > 0.1)
            .map(|(i, (&j, &s))| (i as u32, (j as u32, s)))
            .collect();
        let same = got
            .iter()
            .filter(|m| {
                want.get(&m.query)
                    .is_some_and(|&(j, s)| j == m.train && (s - m.score).abs() < 1e-3)
            })
            .count();
        eprintln!(
            "lighterglue: {} matches, python {}, identical {same}",
            got.len(),
            want.len()
        );
        assert!(want.len() > 100);
        let union = got.len() + want.len() - same;
        assert!(
            same as f32 >= 0.98 * union as f32,
            "{same} identical of {union}"
        );
    }

    #[test]
    fn empty_and_wrong_inputs_do_not_run_the_model() {
        init_runtime().expect("ONNX Runtime is required (scripts/setup-onnxruntime.sh)");
        let lg = LightGlue::load_lighterglue().unwrap();
        let a = reference_features("xfeat_input");
        assert!(lg
            .match_features(&Features::empty(64), (10, 10), &a, (320, 256))
            .unwrap()
            .is_empty());
        assert!(lg
            .match_features(&a, (320, 256), &Features::empty(64), (10, 10))
            .unwrap()
            .is_empty());
        assert!(lg
            .match_features(&Features::empty(128), (10, 10), &a, (320, 256))
            .is_err());
        assert!(lg.match_features(&a, (0, 256), &a, (320, 256)).is_err());
    }
}
