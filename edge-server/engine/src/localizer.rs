//! One photo in, one [`Outcome`] out: the pipeline that ties the modules together.
//!
//! decode -> normalise (north-up by the compass heading, map resolution by altitude and
//! field of view) -> correspond (a [`Method`]) -> RANSAC homography -> sanity checks ->
//! point below the drone -> lat/lon, error estimate and confidence. When the compass heading
//! gives a weak answer, nearby headings are tried: the thesis' compass was off by ~15 deg.

use std::borrow::Cow;
use std::cmp::Reverse;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

use nalgebra::Point2;

use crate::calibration;
use crate::camera::GroundSlope;
use crate::geometry::{
    ransac_homography, refit_affine, shape_at, Homography, HomographyFit, HomographyShape,
    PointPair, RansacParams, PERSPECTIVE_REFERENCE_PX,
};
use crate::localizability::CellClass;
use crate::map_index::{choose_level, Level, MapIndex};
use crate::method::{Correspondences, Method, Region, Scope};
use crate::outcome::{NoFixReason, Outcome, StageTimes};
use crate::photo::{self, NormalisedPhoto, PhotoGeometry, Warp, DEFAULT_HFOV_DEG};
use crate::retrieval::WindowRect;
use crate::terrain::{AltitudeRef, Dem};
use crate::EngineError;
use wildfix_dataset::exif::exif_hfov_deg;
use wildfix_dataset::PhotoMeta;
use wildfix_geo::{Area, EastNorth, Fix, Heading, LatLon, Metres, Prior};

/// What the localizer is told about a photo: its pixels and the drone's own estimates.
/// There is deliberately no ground truth in here.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PhotoRequest {
    /// Encoded image (JPEG or PNG).
    pub bytes: Vec<u8>,
    /// Altitude above ground, metres.
    pub altitude: Option<f64>,
    /// Compass heading of the image top, degrees clockwise from north; `None` when unknown.
    pub yaw_deg: Option<f64>,
    /// Gimbal pitch (-90 = nadir).
    pub pitch_deg: Option<f64>,
    /// Gimbal roll.
    pub roll_deg: Option<f64>,
    /// Horizontal field of view; `None` to read it from EXIF or use the localizer's default.
    pub hfov_deg: Option<f64>,
    /// Where the drone is believed to be, if anywhere.
    pub prior: Option<Prior>,
    /// When an answer stops being useful (the frame's budget): the search ends there and
    /// answers with what it found, or [`NoFixReason::Deadline`]. `None`: no limit.
    pub deadline: Option<Instant>,
    /// Raised by the caller when the answer is no longer wanted at all (its drone moved on
    /// to a newer frame): the search ends at its next check with [`NoFixReason::Cancelled`].
    pub cancel: Cancel,
}

/// A flag that ends a photo's search early, checked where the deadline is; clones share it.
#[derive(Debug, Clone, Default)]
pub struct Cancel(Arc<AtomicBool>);

impl Cancel {
    /// Asks the search holding this flag (or a clone) to stop.
    pub fn cancel(&self) {
        self.0.store(true, Ordering::Relaxed);
    }

    /// Whether [`Cancel::cancel`] was called.
    pub fn is_cancelled(&self) -> bool {
        self.0.load(Ordering::Relaxed)
    }
}

/// Two requests are equal only when they share one flag.
impl PartialEq for Cancel {
    fn eq(&self, other: &Self) -> bool {
        Arc::ptr_eq(&self.0, &other.0)
    }
}

impl PhotoRequest {
    /// Why the search must end now, if it must: cancelled, or past its deadline.
    fn ended(&self, attempts: usize) -> Option<NoFixReason> {
        if self.cancel.is_cancelled() {
            Some(NoFixReason::Cancelled { attempts })
        } else if self.deadline.is_some_and(|d| Instant::now() >= d) {
            Some(NoFixReason::Deadline { attempts })
        } else {
            None
        }
    }
}

impl PhotoRequest {
    /// A request from a metadata row and the image bytes; the truth columns are dropped here.
    pub fn from_meta(meta: &PhotoMeta, bytes: Vec<u8>) -> Self {
        Self {
            bytes,
            altitude: meta.altitude,
            yaw_deg: meta.gimbal_yaw,
            pitch_deg: meta.gimbal_pitch,
            roll_deg: meta.gimbal_roll,
            hfov_deg: meta.hfov_deg,
            prior: meta.prior,
            deadline: None,
            cancel: Cancel::default(),
        }
    }
}

/// Tuning of the pipeline and of the bar a fix must clear.
#[derive(Debug, Clone, PartialEq)]
pub struct LocalizerParams {
    /// Field of view used when neither the request nor EXIF give one.
    pub default_hfov_deg: f64,
    /// Offsets from the compass heading tried in order while the answer is weak.
    pub heading_offsets_deg: Vec<f64>,
    /// Step of the headings tried when the compass heading is unknown (twice the widest
    /// turn at a level with turned copies, when that is wider).
    pub unknown_heading_step_deg: f64,
    /// Inliers at which an attempt is accepted without trying further headings.
    pub strong_inliers: usize,
    /// Fewer inliers than this is a no-fix.
    pub min_inliers: usize,
    /// Inliers (the search's, or its refinement's when more) at which the inlier part of the
    /// confidence reaches 0.5.
    pub half_confidence_inliers: f64,
    /// Fixes below this confidence are reported as no-fix.
    pub min_confidence: f64,
    /// A runner-up place with more than this share of the best inliers makes the answer ambiguous.
    pub ambiguity_ratio: f64,
    /// Accepted range of the homography's scale relative to the expected one.
    pub scale_range: (f64, f64),
    /// Scale factors tried, after the compass headings, on a photo still weak.
    pub scale_factors: Vec<f64>,
    /// The scale retries are made only when some heading found at least this many inliers:
    /// a photo with next to none at every heading is off the map or featureless, and its
    /// scale is not what is wrong (they would double its time for nothing).
    pub scale_retry_min_inliers: usize,
    /// Largest accepted ratio of the local affine's singular values.
    pub max_anisotropy: f64,
    /// Largest accepted projective distortion (see [`crate::geometry::HomographyShape`]).
    pub max_perspective: f64,
    /// Largest accepted difference between the recovered and the compass heading, degrees.
    pub max_heading_error_deg: f64,
    /// Uncertainty of the gimbal attitude, degrees, for the error estimate.
    pub attitude_sigma_deg: f64,
    /// Relative uncertainty (standard deviation) of a reported altitude above the ground:
    /// how far a photo without a field of view trusts the focal length its altitude and
    /// measured scale give, against the one its keystone measures ([`crate::calibration`]).
    pub altitude_sigma: f64,
    /// Relative uncertainty of [`LocalizerParams::default_hfov_deg`]'s focal length for a
    /// photo whose field of view was not given (the other prior of that measurement).
    pub unknown_lens_sigma: f64,
    /// Accuracy of the map's georeference against GNSS, metres, for the error estimate
    /// (satellite mosaics are typically registered to a few metres).
    pub map_sigma_m: f64,
    /// Factors on the error estimate of a fix in a fair and in a poor cell of the map's
    /// localizability layer (a good cell's, or one without imagery, is unchanged): there
    /// the inliers come from fewer or repeated keypoints, and the residuals understate the
    /// tail. On the full map's hard sets (seeds 42 and 7, 133 fixes) the 90th-percentile
    /// error in fair cells was 1.2x, in poor cells 2.0x that in good cells (docs/BENCHMARKS.md).
    pub cell_error_factors: (f64, f64),
    /// Below this many inliers the model is affine: a full homography's perspective terms
    /// would be fitted to noise.
    pub homography_min_inliers: usize,
    /// Largest normalised photo, in pixels of its pyramid level, that is matched: altitude
    /// and field of view decide the footprint, so a frame claiming 1000 m and 100 deg would
    /// otherwise become ~60 MP at the finest level and take gigabytes. Such a photo is
    /// matched at a coarser level; beyond the coarsest it is an invalid-metadata no-fix at
    /// the cost of reading its header. Retries that would exceed it are skipped.
    pub max_normalised_pixels: f64,
    /// A photo without a prior is matched against the map windows retrieval finds most like
    /// it ([`Scope::Shortlist`]), as many keypoints as this many of its own footprints hold
    /// at the map's density, so its cost does not grow with the map's area. Infinite: the
    /// whole map.
    pub shortlist_footprints: f64,
    /// When no attempt of a search without a prior found `min_inliers`, its first this many
    /// headings are tried again over the whole level, place by place ([`Scope::Sweep`]):
    /// retrieval ranks a hazy, clouded or season-shifted photo's true place low, and a match
    /// against the whole level at once loses its true pairs to look-alikes elsewhere, but
    /// within its own place they stand out, as within a prior's region.
    pub sweep_headings: usize,
    /// ... and then the compass heading at the first this many of `scale_factors` (unless
    /// no attempt reached `scale_retry_min_inliers`, as in the search; its footprint may
    /// stick out of a place by a quarter of a block). At a level with turned copies the
    /// headings are the compass's alone, and a sweep matches the map's own keypoints.
    pub sweep_scales: usize,
    /// ... on a level of at most this many keypoints (~2 km² of imagery at 0.175 m/px): a
    /// sweep's attempt matches the whole level, ~0.15 s on the WildNav map's finest level
    /// and about half a second at the bound on 2 cores, and the deadline and cancel end a
    /// sweep only between attempts; on larger levels the search ends with retrieval.
    pub sweep_max_keypoints: usize,
    /// Normalised pixels one photo's search may extract over all its attempts: the retries
    /// stop there, so a photo's time is bounded whatever its metadata claims (a sweep, at
    /// most `sweep_headings + sweep_scales` attempts more, has a budget of its own).
    pub max_search_pixels: f64,
    /// The refinement is skipped when the match has this many inliers (its model is already
    /// well determined) ...
    pub settled_inliers: usize,
    /// ... or its heading is within this many degrees of the one assumed ...
    pub settled_heading_deg: f64,
    /// ... and its scale within this fraction of 1: re-extracting would see the same photo.
    pub settled_scale: f64,
    /// RANSAC settings.
    pub ransac: RansacParams,
}

impl Default for LocalizerParams {
    fn default() -> Self {
        Self {
            default_hfov_deg: DEFAULT_HFOV_DEG,
            // XFeat's descriptors are not rotation invariant: 15 deg steps leave no heading
            // more than 7.5 deg from a try (with 20 deg steps a real WildNav photo whose
            // heading fell between two tries was lost on the full map).
            heading_offsets_deg: vec![0.0, 15.0, -15.0, 30.0, -30.0, 45.0, -45.0],
            unknown_heading_step_deg: 30.0,
            strong_inliers: 30,
            min_inliers: 20,
            half_confidence_inliers: 28.0,
            min_confidence: 0.5,
            ambiguity_ratio: 0.5,
            scale_range: (0.6, 1.65),
            // Larger first: on both simulated sets 1.25 rescued photos, 0.8 none.
            scale_factors: vec![1.25, 0.8],
            scale_retry_min_inliers: 10,
            max_anisotropy: 1.35,
            max_perspective: 0.35,
            max_heading_error_deg: 75.0,
            attitude_sigma_deg: 0.5,
            // Barometric or rangefinder heights over uneven ground, and the hard sets'
            // uniform errors of up to 15% (a standard deviation of 8.7%).
            altitude_sigma: 0.1,
            // Drone cameras of 66-82 deg within one standard deviation of the default 73.7.
            unknown_lens_sigma: 0.15,
            map_sigma_m: 3.0,
            cell_error_factors: (1.25, 2.0),
            homography_min_inliers: 100,
            // A photo is normalised near its own resolution (a 640x480 one to 0.3-0.6 MP
            // depending on its heading), so this bounds XFeat's memory (roughly 150-250 B per
            // pixel) to ~250 MB and a search's extraction to about 20 such attempts.
            max_normalised_pixels: 1.2e6,
            shortlist_footprints: 4.0,
            // The compass and 15 deg either side: the heading of the photos the sweep fixes.
            sweep_headings: 3,
            // A reported altitude 15% low with a lens 10 deg wider than the default's.
            sweep_scales: 1,
            sweep_max_keypoints: 250_000,
            max_search_pixels: 6.0e6,
            settled_inliers: 150,
            settled_heading_deg: 4.0,
            settled_scale: 0.05,
            ransac: RansacParams::default(),
        }
    }
}

impl LocalizerParams {
    /// The factor on the error estimate of a fix in a cell of class `class`.
    pub fn cell_error_factor(&self, class: CellClass) -> f64 {
        match class {
            CellClass::Fair => self.cell_error_factors.0,
            CellClass::Poor => self.cell_error_factors.1,
            CellClass::Good | CellClass::NoImagery => 1.0,
        }
    }
}

/// Photos are decoded at this multiple of the size their normalisation needs: room for the
/// scale retries and the refinement, which may enlarge it.
const DECODE_MARGIN: f64 = 2.0;

/// A photo's pyramid level is chosen as if it were at most this many pixels wide: the
/// extractor's time and memory grow with the normalised photo, which the level sets, and the
/// pipeline's budgets are those of a 640-px-wide photo. An 8000x6000 JPEG from 120 m would
/// otherwise be matched at 0.175 m/px, ~1 MP, for 1.9x the memory of the same view at 640 px.
const MATCHED_WIDTH_PX: f64 = 640.0;

/// The localization engine for one map and one method.
pub struct Localizer {
    index: Arc<MapIndex>,
    method: Box<dyn Method>,
    params: LocalizerParams,
    terrain: Option<Terrain>,
}

/// The ground under the photos: a terrain model and what the requests' altitudes are
/// measured from.
#[derive(Debug)]
pub struct Terrain {
    /// Ground heights above mean sea level.
    pub dem: Dem,
    /// What request altitudes are relative to.
    pub reference: AltitudeRef,
    /// Height of the take-off point above mean sea level (for [`AltitudeRef::TakeOff`]).
    pub takeoff_msl: Option<Metres>,
}

impl Terrain {
    /// Checks that the reference can be resolved: above take-off needs the take-off height.
    pub fn new(
        dem: Dem,
        reference: AltitudeRef,
        takeoff_msl: Option<Metres>,
    ) -> Result<Self, EngineError> {
        if reference == AltitudeRef::TakeOff && takeoff_msl.is_none() {
            return Err(EngineError::Invalid(
                "altitudes above take-off need the take-off height (--takeoff-msl-m, or \
                 --takeoff LAT,LON to read it from the terrain model)"
                    .into(),
            ));
        }
        Ok(Self {
            dem,
            reference,
            takeoff_msl,
        })
    }

    /// The drone's height above mean sea level from a request altitude.
    fn camera_msl(&self, altitude: f64) -> f64 {
        match self.reference {
            AltitudeRef::TakeOff => self.takeoff_msl.map_or(0.0, |h| h.0) + altitude,
            AltitudeRef::Msl => altitude,
            // Above the ground already: the terrain is not needed for the scale.
            AltitudeRef::Ground => altitude,
        }
    }

    /// The slope of the ground around `at`: a plane fitted to the model's heights on a 3 x 3
    /// grid `spacing` apart, so it is the footprint's slope rather than a post's. Level where
    /// fewer than three heights (or only collinear ones) are known.
    fn slope_at(&self, at: LatLon, spacing: f64) -> GroundSlope {
        // Normal equations of h = c + east * x + north * y.
        let (mut ata, mut atb) = (
            nalgebra::Matrix3::<f64>::zeros(),
            nalgebra::Vector3::zeros(),
        );
        for i in -1..=1 {
            for j in -1..=1 {
                let (x, y) = (f64::from(i) * spacing, f64::from(j) * spacing);
                let offset = EastNorth {
                    east: Metres(x),
                    north: Metres(y),
                };
                let Some(h) = at.moved_by(offset).ok().and_then(|p| self.dem.height(p)) else {
                    continue;
                };
                let row = nalgebra::Vector3::new(1.0, x, y);
                ata += row * row.transpose();
                atb += row * h.0;
            }
        }
        ata.try_inverse()
            .map(|inv| inv * atb)
            .filter(|v| v[1].is_finite() && v[2].is_finite())
            .map_or(GroundSlope::LEVEL, |v| GroundSlope {
                east: v[1],
                north: v[2],
            })
    }
}

/// A fix whose ground height differs from the one assumed by more than this share of the
/// altitude is localized again with the height under the fix (the photo's scale changes by
/// as much).
const TERRAIN_RESETTLE: f64 = 0.02;
/// A fix on ground whose slope differs from the one assumed by more than this (rise per metre,
/// ~1 deg) is localized again too: an affine model's nadir moves by ~0.24 x the difference x
/// the altitude (see [`Camera::ground_homography_on`](crate::camera::Camera::ground_homography_on)).
const TERRAIN_RESETTLE_SLOPE: f64 = 0.02;
/// Grid spacing of the slope fit around a photo, as a share of its height above the ground:
/// about half its footprint's half-width (a 70-80 deg field of view).
const TERRAIN_SLOPE_SPACING: f64 = 0.4;
/// Radius of the second pass's search around the first fix.
const TERRAIN_RESETTLE_RADIUS_M: f64 = 100.0;
/// Lowest height above the terrain a request may resolve to.
const MIN_HEIGHT_ABOVE_GROUND_M: f64 = 5.0;

/// Which metadata values were given rather than assumed.
#[derive(Debug, Clone, Copy)]
struct Known {
    /// A compass heading was given.
    yaw: bool,
    /// The field of view came from the request or EXIF, not the default.
    hfov: bool,
}

/// A photo as read: its pixels (decoded at the size its level needs), their checked
/// geometry, what was given, and the pyramid level it is matched at.
struct Photo {
    gray: image::GrayImage,
    geom: PhotoGeometry,
    known: Known,
    level: usize,
    /// The ground's slope under the photo (level without a terrain model).
    slope: GroundSlope,
}

impl Photo {
    fn centre(&self) -> Point2<f64> {
        let (w, h) = self.gray.dimensions();
        Point2::new(f64::from(w) / 2.0, f64::from(h) / 2.0)
    }
}

/// One heading tried: the normalised photo, its correspondences and the best model.
struct Attempt {
    photo: NormalisedPhoto,
    /// Normalisation scale relative to what altitude and field of view predict.
    scale_factor: f64,
    corr: Correspondences,
    fit: Option<HomographyFit>,
}

impl Attempt {
    fn inliers(&self) -> usize {
        self.fit.as_ref().map_or(0, |f| f.inliers.len())
    }
}

impl Localizer {
    /// A localizer over `index` registering photos with `method`.
    pub fn new(index: Arc<MapIndex>, method: Box<dyn Method>, params: LocalizerParams) -> Self {
        Self {
            index,
            method,
            params,
            terrain: None,
        }
    }

    /// The same localizer, with altitudes taken relative to `terrain`.
    pub fn with_terrain(mut self, terrain: Terrain) -> Self {
        self.terrain = Some(terrain);
        self
    }

    /// The map index in use.
    pub fn index(&self) -> &MapIndex {
        &self.index
    }

    /// Name of the registration method.
    pub fn method_name(&self) -> String {
        self.method.name()
    }

    /// Localizes one photo. Never fails: problems with the input end as a no-fix with a reason.
    pub fn localize(&self, request: &PhotoRequest) -> Outcome {
        let start = Instant::now();
        let mut trace = Trace::default();
        // Not even decoded when it ended before it started.
        let result = match request.ended(0) {
            Some(ended) => Err(ended),
            None => self.on_terrain(request, &mut trace),
        };
        trace.times.total = start.elapsed();
        Outcome {
            result,
            times: trace.times,
            shortlist: trace.shortlist,
        }
    }

    /// [`Localizer::run`] with the altitude taken above the ground under the photo: first the
    /// ground at the prior's centre (or the map's), then, when the fix lands on ground of
    /// another height, once more around the fix with the height there.
    fn on_terrain(&self, req: &PhotoRequest, trace: &mut Trace) -> Result<Fix, NoFixReason> {
        let Some(terrain) = self
            .terrain
            .as_ref()
            .filter(|t| t.reference != AltitudeRef::Ground)
        else {
            return self.run(req, GroundSlope::LEVEL, trace);
        };
        let guess = req.prior.map_or_else(|| self.map_centre(), |p| p.centre);
        let (first, slope) = self.above_ground(terrain, req, guess)?;
        let fix = self.run(&first, slope, trace)?;
        let (Some(assumed), Some(there)) = (
            self.ground_at(terrain, guess),
            terrain.dem.height(fix.position),
        ) else {
            return Ok(fix);
        };
        let agl = first.altitude.unwrap_or(0.0);
        let slope_there = terrain.slope_at(fix.position, TERRAIN_SLOPE_SPACING * agl);
        let slope_change = (slope_there.east - slope.east).hypot(slope_there.north - slope.north);
        if (there.0 - assumed.0).abs() <= TERRAIN_RESETTLE * agl
            && slope_change <= TERRAIN_RESETTLE_SLOPE
        {
            return Ok(fix);
        }
        let (second, slope) = self.above_ground(terrain, req, fix.position)?;
        let mut second = second.into_owned();
        second.prior = Some(Prior {
            centre: fix.position,
            radius: Metres(TERRAIN_RESETTLE_RADIUS_M.max(3.0 * fix.error_estimate.0)),
        });
        // The first fix passed every check; keep it if the better-scaled pass finds nothing.
        Ok(self.run(&second, slope, trace).unwrap_or(fix))
    }

    fn map_centre(&self) -> LatLon {
        let (nw, se) = self.index.map.bounds();
        LatLon::new(
            (nw.lat_deg() + se.lat_deg()) / 2.0,
            (nw.lon_deg() + se.lon_deg()) / 2.0,
        )
        .expect("valid by construction")
    }

    /// Ground height at `at`, or at the map's centre when the terrain model misses `at`.
    fn ground_at(&self, terrain: &Terrain, at: LatLon) -> Option<Metres> {
        terrain
            .dem
            .height(at)
            .or_else(|| terrain.dem.height(self.map_centre()))
    }

    /// The request with its altitude above the terrain at `at` (see [`Localizer::ground_at`]),
    /// and the ground's slope there.
    fn above_ground<'r>(
        &self,
        terrain: &Terrain,
        req: &'r PhotoRequest,
        at: LatLon,
    ) -> Result<(Cow<'r, PhotoRequest>, GroundSlope), NoFixReason> {
        let Some(altitude) = req.altitude else {
            return Ok((Cow::Borrowed(req), GroundSlope::LEVEL));
        };
        // Where the model has a height: `at`, or else the map's centre.
        let at = if terrain.dem.height(at).is_some() {
            at
        } else {
            self.map_centre()
        };
        let ground = self.ground_at(terrain, at).ok_or_else(|| {
            NoFixReason::InvalidMetadata(
                "the terrain model does not cover the map: no ground height".into(),
            )
        })?;
        let agl = terrain.camera_msl(altitude) - ground.0;
        if agl < MIN_HEIGHT_ABOVE_GROUND_M {
            return Err(NoFixReason::InvalidMetadata(format!(
                "altitude {altitude:.0} m ({:?}) is {agl:.0} m above the terrain ({:.0} m MSL)",
                terrain.reference, ground.0
            )));
        }
        let request = PhotoRequest {
            altitude: Some(agl),
            ..req.clone()
        };
        let slope = terrain.slope_at(at, TERRAIN_SLOPE_SPACING * agl);
        Ok((Cow::Owned(request), slope))
    }

    /// Decode, pyramid level, search over headings and scales, distinctiveness, local
    /// refinement, then the verdict.
    fn run(
        &self,
        req: &PhotoRequest,
        slope: GroundSlope,
        trace: &mut Trace,
    ) -> Result<Fix, NoFixReason> {
        let t = Instant::now();
        let photo = self.read(req, slope)?;
        trace.times.decode += t.elapsed();

        // How far the photo reaches on the ground from its centre, in level pixels.
        let nominal = self.warp(&photo, photo.geom.attitude.yaw, 1.0);
        let reach_px = nominal.reach_px();
        let scope = match req.prior {
            None => Scope::Shortlist {
                keypoints: self.shortlist_keypoints(nominal.pixels()),
            },
            Some(prior) => Scope::Region(self.prior_region(prior, reach_px, photo.level)?),
        };

        // Compass headings at the metadata's scale first; then, for a photo still weak, the
        // nearest headings at scales 20% off (barometric altitude over uneven ground, an
        // unknown lens).
        let headings = self.headings(&photo.geom, photo.known.yaw, photo.level);
        let nearest = headings.len().min(3);
        let candidates = headings.iter().map(|&h| (h, 1.0)).chain(
            self.params
                .scale_factors
                .iter()
                .flat_map(|&f| headings[..nearest].iter().map(move |&h| (h, f))),
        );
        let mut attempts = Vec::new();
        let mut cut = self.search(&photo, candidates, scope, req, trace, &mut attempts)?;
        // Nothing near a fit: the last resort, the whole level place by place.
        if cut.is_none() && self.sweeps(&photo, scope, &attempts) {
            let again = headings.iter().take(self.params.sweep_headings);
            let scales = self
                .params
                .scale_factors
                .iter()
                .take(self.params.sweep_scales);
            let compass = headings.first().copied();
            let swept = again.map(|&h| (h, 1.0)).chain(
                compass
                    .into_iter()
                    .flat_map(|h| scales.clone().map(move |&f| (h, f))),
            );
            let sweep = Scope::Sweep { block_px: reach_px };
            cut = self.search(&photo, swept, sweep, req, trace, &mut attempts)?;
        }
        let best = (0..attempts.len()).max_by_key(|&i| attempts[i].inliers());
        let found = best.map_or(0, |i| attempts[i].inliers());
        if let Some(i) = best.filter(|&i| !attempts[i].corr.shortlist.is_empty()) {
            trace.shortlist = self.areas(photo.level, &attempts[i].corr.shortlist);
        }
        // No attempt at all (a deadline already past) is never a fix, whatever the bar.
        let best_i = match (best, cut) {
            (Some(i), _) if found >= self.params.min_inliers => i,
            (_, Some(ended)) => return Err(ended),
            _ => {
                return Err(NoFixReason::TooFewInliers {
                    found,
                    needed: self.params.min_inliers,
                })
            }
        };

        // Distinctiveness is judged on the global attempts, where every place had the same chance.
        let t = Instant::now();
        let global = photo_to_map(&attempts[best_i]);
        let centre_map = global.apply(photo.centre()).ok_or_else(|| {
            NoFixReason::DegenerateGeometry("photo centre maps to infinity".into())
        })?;
        let second = self.runner_up(&photo, &attempts, centre_map, reach_px);
        trace.times.ransac += t.elapsed();
        if second as f64 > self.params.ambiguity_ratio * found as f64 {
            return Err(NoFixReason::Ambiguous {
                best: found,
                second,
            });
        }

        // Refine: re-normalise with the heading and scale the match revealed and match only
        // around the place found, so descriptors compare at their best. Not needed when the
        // match confirmed what was assumed; past the deadline the match is judged as it is.
        let refined = if req.ended(0).is_some() {
            None
        } else {
            self.refine(
                &photo,
                &attempts[best_i],
                &global,
                centre_map,
                reach_px,
                trace,
            )?
        };
        let t = Instant::now();
        // Through a level's turned copies a search attempt counts pairs of several turns; the
        // refinement, at the heading found on the map's own keypoints, replaces it once strong.
        let turned = !self.method.turns(photo.level).is_empty();
        let chosen = match &refined {
            Some(r) if r.inliers() >= found => r,
            Some(r) if turned && r.inliers() >= self.params.strong_inliers => r,
            _ => &attempts[best_i],
        };
        let verdict = self.judge(&photo, chosen, found, second);
        trace.times.ransac += t.elapsed();
        verdict
    }

    /// The photo's size from its header, its checked geometry, the pyramid level that suits
    /// its ground resolution, then its pixels decoded at the size that level needs.
    fn read(&self, req: &PhotoRequest, slope: GroundSlope) -> Result<Photo, NoFixReason> {
        let size = photo::probe_size(&req.bytes).map_err(NoFixReason::UnreadableImage)?;
        let given_hfov = req.hfov_deg.or_else(|| exif_hfov_deg(&req.bytes));
        let hfov = given_hfov.unwrap_or(self.params.default_hfov_deg);
        let geometry = |size| {
            PhotoGeometry::new(
                size,
                hfov,
                req.altitude,
                req.yaw_deg,
                req.pitch_deg,
                req.roll_deg,
            )
            .map_err(NoFixReason::InvalidMetadata)
        };
        let (geom, yaw) = geometry(size)?;
        let known = Known {
            yaw,
            hfov: given_hfov.is_some(),
        };
        let level = self.level_for(&geom, hfov)?;
        // Normalised pixels per photo pixel at the centre; decoded with room for the scale
        // retries and the refinement.
        let scale = geom.camera.nadir_gsd(geom.altitude).0 / self.index.levels[level].gsd().0;
        let gray = photo::decode_gray(&req.bytes, DECODE_MARGIN * scale)
            .map_err(NoFixReason::UnreadableImage)?;
        let (geom, _) = geometry(gray.dimensions())?;
        Ok(Photo {
            gray,
            geom,
            known,
            level,
            slope,
        })
    }

    /// The pyramid level nearest to the photo's own ground resolution (that of a photo
    /// [`MATCHED_WIDTH_PX`] wide, for a wider one) whose normalised photo stays within
    /// [`LocalizerParams::max_normalised_pixels`], coarser when it does not.
    fn level_for(&self, geom: &PhotoGeometry, hfov: f64) -> Result<usize, NoFixReason> {
        let usable = &self.index.levels[..self.method.levels().min(self.index.levels.len())];
        let gsds: Vec<Metres> = usable.iter().map(Level::gsd).collect();
        let native = geom.camera.nadir_gsd(geom.altitude);
        let photo_gsd = level_resolution(&geom.camera, geom.altitude);
        let fits = |i: usize| {
            let altitude_px = geom.altitude.0 / gsds[i].0;
            Warp::new(&geom.camera, &geom.attitude, altitude_px).pixels()
                <= self.params.max_normalised_pixels
        };
        choose_level(&gsds, photo_gsd, fits).ok_or_else(|| {
            let coarsest = gsds.last().copied().unwrap_or_default();
            let altitude_px = geom.altitude.0 / coarsest.0;
            let canvas = Warp::new(&geom.camera, &geom.attitude, altitude_px).pixels();
            NoFixReason::InvalidMetadata(format!(
                "altitude {:.0} m with a {hfov:.0} deg field of view: the photo spans {:.0} m, \
                 {:.1} MP even at the map's coarsest level ({:.2} m/px), beyond the {:.1} MP matched",
                geom.altitude.0,
                f64::from(geom.camera.width) * native.0,
                canvas / 1e6,
                coarsest.0,
                self.params.max_normalised_pixels / 1e6
            ))
        })
    }

    /// The normalisation of `photo` at `heading`, `factor` times the scale its altitude and
    /// field of view predict, at its level, onto the ground's slope under it.
    fn warp(&self, photo: &Photo, heading: Heading, factor: f64) -> Warp {
        let attitude = wildfix_geo::Attitude {
            yaw: heading,
            ..photo.geom.attitude
        };
        let gsd = self.index.levels[photo.level].gsd().0;
        Warp::on_slope(
            &photo.geom.camera,
            &attitude,
            photo.geom.altitude.0 * factor / gsd,
            photo.slope,
        )
    }

    /// Headings to try: around the compass when one was given (less the offsets the
    /// method's match at `level` covers), else the whole circle, in steps that match's turns
    /// widen.
    fn headings(&self, geom: &PhotoGeometry, yaw_known: bool, level: usize) -> Vec<Heading> {
        if yaw_known {
            let covered = self.method.turns(level);
            self.params
                .heading_offsets_deg
                .iter()
                .filter(|&&o| !covered.iter().any(|&t| (t - o).abs() < 1e-6))
                .filter_map(|o| Heading::from_degrees(geom.attitude.yaw.degrees() + o))
                .collect()
        } else {
            // A try covers the headings its level's turned copies stand in for (15 deg apart,
            // each as wide as a compass offset's try): 4 tries instead of 12 with +-45.
            let turned = self
                .method
                .turns(level)
                .iter()
                .fold(0.0_f64, |widest, t| widest.max(t.abs()));
            let step = self
                .params
                .unknown_heading_step_deg
                .max(2.0 * turned)
                .max(5.0);
            (0..(360.0 / step).ceil() as usize)
                .filter_map(|i| Heading::from_degrees(i as f64 * step))
                .collect()
        }
    }

    /// Whether a search in `scope` whose `attempts` all stayed under `min_inliers` sweeps
    /// the level ([`LocalizerParams::sweep_headings`]): without a prior, with a compass, on
    /// a level small enough.
    fn sweeps(&self, photo: &Photo, scope: Scope, attempts: &[Attempt]) -> bool {
        // Without a compass the first headings are 0, 30 and 60 deg: a sixth of the circle
        // for the dearest attempts there are.
        matches!(scope, Scope::Shortlist { .. })
            && photo.known.yaw
            && self.params.sweep_headings + self.params.sweep_scales > 0
            && attempts
                .iter()
                .all(|a| a.inliers() < self.params.min_inliers)
            && self.index.levels[photo.level].features.len() <= self.params.sweep_max_keypoints
    }

    /// One attempt per `(heading, scale factor)` candidate, in order, added to `attempts`,
    /// until one is strong or the request ended (deadline or cancel: then the search is cut,
    /// and says why), its work budget is spent, or the scale retries are due for a photo no
    /// heading matched at all. Candidates whose normalised photo would exceed the size
    /// matched are skipped.
    fn search(
        &self,
        photo: &Photo,
        candidates: impl Iterator<Item = (Heading, f64)>,
        scope: Scope,
        req: &PhotoRequest,
        trace: &mut Trace,
        attempts: &mut Vec<Attempt>,
    ) -> Result<Option<NoFixReason>, NoFixReason> {
        let mut work = 0.0;
        for (heading, factor) in candidates {
            let best = attempts.iter().map(Attempt::inliers).max().unwrap_or(0);
            let hopeless = factor != 1.0 && best < self.params.scale_retry_min_inliers;
            if work >= self.params.max_search_pixels || hopeless {
                break;
            }
            if let Some(ended) = req.ended(attempts.len()) {
                return Ok(Some(ended));
            }
            let Some(attempt) =
                self.attempt(photo, heading, factor, scope, trace)
                    .map_err(|e| match e {
                        EngineError::Image { reason, .. } => NoFixReason::UnreadableImage(reason),
                        other => NoFixReason::Internal(other.to_string()),
                    })?
            else {
                continue;
            };
            if attempt.corr.photo_points < self.params.min_inliers {
                return Err(NoFixReason::NoFeatures {
                    found: attempt.corr.photo_points,
                });
            }
            let strong = attempt.inliers() >= self.params.strong_inliers;
            work += pixels(&attempt.photo);
            attempts.push(attempt);
            if strong {
                break;
            }
        }
        Ok(None)
    }

    /// Inliers of the best model among pairs away from `centre_map`, over every attempt,
    /// counting only a model some nadir view of the map could have (the checks of
    /// [`Localizer::check_shape`]): a rival place must be one the photo could show. Outliers
    /// agree by chance more often where they crowd into a few windows (the look-alikes a
    /// retrieval shortlist holds), and such chance models have an arbitrary scale or shear.
    fn runner_up(
        &self,
        photo: &Photo,
        attempts: &[Attempt],
        centre_map: Point2<f64>,
        reach_px: f64,
    ) -> usize {
        attempts
            .iter()
            .flat_map(|a| {
                std::iter::once(&a.corr.pairs)
                    .chain(&a.corr.rivals)
                    .map(move |p| (a, p))
            })
            .map(|(a, pairs)| {
                let away: Vec<PointPair> = pairs
                    .iter()
                    .filter(|q| (q.map - centre_map).norm() > reach_px)
                    .copied()
                    .collect();
                let Some(fit) = ransac_homography(&away, &self.params.ransac) else {
                    return 0;
                };
                let plausible =
                    a.photo.from_photo().apply(photo.centre()).is_some_and(|c| {
                        self.check_shape(a, &shape_at(&fit.homography, c)).is_ok()
                    });
                if plausible {
                    fit.inliers.len()
                } else {
                    0
                }
            })
            .max()
            .unwrap_or(0)
    }

    /// A second attempt at the heading and scale recovered by `best`, within the photo's
    /// reach of where it was found; `None` when `best` is settled already (see
    /// [`LocalizerParams::settled_inliers`]): one pass is enough for a photo whose metadata
    /// the match confirmed or whose model is well supported.
    fn refine(
        &self,
        photo: &Photo,
        best: &Attempt,
        global: &Homography,
        centre_map: Point2<f64>,
        reach_px: f64,
        trace: &mut Trace,
    ) -> Result<Option<Attempt>, NoFixReason> {
        let Some(fit) = &best.fit else {
            return Ok(None);
        };
        let Some(heading) = recovered_heading(global, photo.centre()) else {
            return Ok(None);
        };
        let Some(norm_centre) = best.photo.from_photo().apply(photo.centre()) else {
            return Ok(None);
        };
        let shape = shape_at(&fit.homography, norm_centre);
        if !shape.scale.is_finite() || !(0.5..2.0).contains(&shape.scale) {
            return Ok(None);
        }
        // A match at a level with turned copies is settled by its heading and scale alone:
        // its support may come from the turned mosaics, resampled, where the map's own
        // keypoints at the heading found place the photo more exactly.
        let turned = !self.method.turns(photo.level).is_empty();
        let settled = !turned && best.inliers() >= self.params.settled_inliers
            || heading.difference(best.photo.heading).abs() <= self.params.settled_heading_deg
                && (shape.scale - 1.0).abs() <= self.params.settled_scale;
        if settled {
            return Ok(None);
        }
        let region = Region {
            centre: crate::map::MapPx {
                x: centre_map.x,
                y: centre_map.y,
            },
            radius_px: reach_px * 1.1,
        };
        self.attempt(
            photo,
            heading,
            best.scale_factor * shape.scale,
            Scope::Place(region),
            trace,
        )
        .map_err(|e| NoFixReason::DegenerateGeometry(e.to_string()))
    }

    /// Map keypoints a search without a prior matches for a photo whose footprint is
    /// `footprint` level pixels (see [`LocalizerParams::shortlist_footprints`]).
    fn shortlist_keypoints(&self, footprint: f64) -> usize {
        let density = self.index.params.keypoints_per_mpx as f64 / 1e6;
        // Saturates: infinitely many footprints are every keypoint.
        (self.params.shortlist_footprints * footprint * density) as usize
    }

    /// The lat/lon boxes of windows of `level`.
    fn areas(&self, level: usize, windows: &[WindowRect]) -> Vec<Area> {
        let georef = &self.index.levels[level].georef;
        windows
            .iter()
            .filter_map(|w| {
                let corner = |x, y| georef.to_latlon(crate::map::MapPx { x, y });
                Some(Area {
                    north_west: corner(w.x0, w.y0)?,
                    south_east: corner(w.x0 + w.side, w.y0 + w.side)?,
                })
            })
            .collect()
    }

    /// The search region for a prior: the prior circle widened by the photo's reach, in the
    /// pixels of `level`.
    fn prior_region(
        &self,
        prior: Prior,
        reach_px: f64,
        level: usize,
    ) -> Result<Region, NoFixReason> {
        let georef = &self.index.levels[level].georef;
        let centre = georef.to_px(prior.centre);
        let radius_px = prior.radius.0 / georef.gsd().0 + reach_px;
        let (w, h) = (f64::from(georef.width), f64::from(georef.height));
        let dx = (centre.x.clamp(0.0, w) - centre.x).abs();
        let dy = (centre.y.clamp(0.0, h) - centre.y).abs();
        if dx.hypot(dy) > radius_px {
            return Err(NoFixReason::OutOfMap);
        }
        Ok(Region { centre, radius_px })
    }

    /// The model of `pairs` in `normalised` (whose photo centre is `centre`): a full homography
    /// or its affine part.
    fn fit(
        &self,
        normalised: &NormalisedPhoto,
        pairs: &[PointPair],
        centre: Option<Point2<f64>>,
    ) -> Option<HomographyFit> {
        let f = ransac_homography(pairs, &self.params.ransac)?;
        // Perspective the attitude does not explain, in a rectified photo with this much
        // support, is relief (tree tops seen from 50-60 m), not the ground's plane: the
        // plane's affine part is the model then.
        let full = f.inliers.len() >= self.params.homography_min_inliers
            && centre.is_some_and(|c| {
                perspective(normalised, &shape_at(&f.homography, c)) <= self.params.max_perspective
            });
        if full {
            Some(f)
        } else {
            refit_affine(pairs, &f, self.params.ransac.threshold_px)
        }
    }

    /// Normalises, corresponds and fits at one heading and scale factor; `None` when that
    /// normalised photo would exceed the size matched.
    fn attempt(
        &self,
        photo: &Photo,
        heading: Heading,
        factor: f64,
        scope: Scope,
        trace: &mut Trace,
    ) -> Result<Option<Attempt>, EngineError> {
        let warp = self.warp(photo, heading, factor);
        if warp.pixels() > self.params.max_normalised_pixels {
            return Ok(None);
        }
        let t = Instant::now();
        let normalised = NormalisedPhoto::new(&photo.gray, warp);
        trace.times.decode += t.elapsed();
        let mut corr = self.method.correspond(&normalised, photo.level, scope)?;
        trace.times.extract += corr.extract;
        trace.times.retrieve += corr.retrieve;
        trace.times.matching += corr.matching;
        let t = Instant::now();
        let centre = normalised.from_photo().apply(photo.centre());
        let mut fits: Vec<Option<HomographyFit>> = std::iter::once(&corr.pairs)
            .chain(&corr.rivals)
            .map(|pairs| self.fit(&normalised, pairs, centre))
            .collect();
        // The place with the most inliers is the attempt's; the others stay its rivals.
        let best = (0..fits.len())
            .max_by_key(|&i| (fits[i].as_ref().map_or(0, |f| f.inliers.len()), Reverse(i)))
            .unwrap_or(0);
        if best > 0 {
            std::mem::swap(&mut corr.pairs, &mut corr.rivals[best - 1]);
        }
        let fit = fits.swap_remove(best);
        trace.times.ransac += t.elapsed();
        tracing::debug!(
            heading = heading.degrees(),
            factor,
            level = photo.level,
            rectified = normalised.rectified,
            photo_points = corr.photo_points,
            pairs = corr.pairs.len(),
            inliers = fit.as_ref().map_or(0, |f| f.inliers.len()),
            "attempt"
        );
        Ok(Some(Attempt {
            photo: normalised,
            scale_factor: factor,
            corr,
            fit,
        }))
    }

    /// Sanity checks and the position below the drone. `found` and `second` are the global
    /// search's best and runner-up inlier counts.
    fn judge(
        &self,
        photo: &Photo,
        best: &Attempt,
        found: usize,
        second: usize,
    ) -> Result<Fix, NoFixReason> {
        let Some(fit) = &best.fit else {
            return Err(NoFixReason::TooFewInliers {
                found: 0,
                needed: self.params.min_inliers,
            });
        };
        let centre_norm = best
            .photo
            .from_photo()
            .apply(photo.centre())
            .ok_or_else(|| NoFixReason::DegenerateGeometry("photo centre off the ground".into()))?;
        // The model's local shape where the photo's centre is, in the normalised frame: a
        // similarity of scale 1 when the metadata was right.
        let shape = shape_at(&fit.homography, centre_norm);
        tracing::debug!(
            ?shape,
            inliers = fit.inliers.len(),
            rms = fit.rms_residual_px,
            "chosen model"
        );
        self.check_shape(best, &shape)?;
        let photo_to_map = photo_to_map(best);
        let heading = self.checked_heading(photo, &photo_to_map)?;
        let scale = shape.scale * best.scale_factor;
        let position = self.nadir_position(photo, best, fit, scale, &photo_to_map)?;
        let (error_estimate, confidence) = self.quality(photo, fit, found, second, position)?;
        Ok(Fix {
            position,
            error_estimate,
            confidence,
            heading,
            inliers: fit.inliers.len(),
        })
    }

    /// Refuses a model whose shape at the photo centre no nadir view of the map can have
    /// (the photo was rectified by its attitude): mirrored, at a scale that altitude and
    /// field of view do not predict, sheared, or with more perspective than the attitude
    /// explains.
    fn check_shape(&self, best: &Attempt, shape: &HomographyShape) -> Result<(), NoFixReason> {
        let p = &self.params;
        let degenerate = |why: String| Err(NoFixReason::DegenerateGeometry(why));
        if shape.reflected {
            return degenerate("mirrored homography".into());
        }
        // Scale relative to what altitude and field of view predict.
        let scale = shape.scale * best.scale_factor;
        if !(p.scale_range.0..=p.scale_range.1).contains(&scale) {
            return degenerate(format!(
                "scale {scale:.2} inconsistent with altitude and field of view"
            ));
        }
        if shape.anisotropy > p.max_anisotropy {
            return degenerate(format!("shear/anisotropy {:.2}", shape.anisotropy));
        }
        let perspective = perspective(&best.photo, shape);
        if perspective > p.max_perspective {
            return degenerate(format!("perspective distortion {perspective:.2}"));
        }
        Ok(())
    }

    /// The heading of the photo's top the match recovered, refused when a known compass
    /// disagrees by more than the bar.
    fn checked_heading(
        &self,
        photo: &Photo,
        photo_to_map: &Homography,
    ) -> Result<Heading, NoFixReason> {
        let heading = recovered_heading(photo_to_map, photo.centre())
            .ok_or_else(|| NoFixReason::DegenerateGeometry("heading undefined".into()))?;
        let off = heading.difference(photo.geom.attitude.yaw);
        if photo.known.yaw && off.abs() > self.params.max_heading_error_deg {
            return Err(NoFixReason::DegenerateGeometry(format!(
                "recovered heading {:.0} deg is {off:.0} deg from the compass",
                heading.degrees()
            )));
        }
        Ok(heading)
    }

    /// Where the drone is: above the nadir pixel (from the gimbal pitch and roll), taken
    /// through the photo-to-map model and the level's georeference. `scale` is the model's
    /// scale against the one altitude and field of view predicted. A photo whose field of
    /// view was guessed has its focal length measured from `fit`'s inliers first
    /// ([`calibration`]), so that neither the guess nor the altitude's error moves its nadir
    /// along its tilt.
    fn nadir_position(
        &self,
        photo: &Photo,
        best: &Attempt,
        fit: &HomographyFit,
        scale: f64,
        photo_to_map: &Homography,
    ) -> Result<LatLon, NoFixReason> {
        let geom = &photo.geom;
        let nadir_map = if photo.known.hfov {
            None
        } else {
            // The default lens's focal length, and the one the reported altitude and the
            // measured ground resolution give.
            let prior = calibration::FocalPrior {
                focal_px: geom.camera.focal_px(),
                sigma: self.params.unknown_lens_sigma,
            }
            .and(calibration::FocalPrior {
                focal_px: geom.camera.focal_px() / scale,
                sigma: self.params.altitude_sigma,
            });
            let pose = calibration::CameraPose {
                camera: geom.camera,
                attitude: geom.attitude,
                slope: photo.slope,
            };
            let pairs: Vec<_> = fit
                .inliers
                .iter()
                .filter_map(|&i| {
                    let pair = best.corr.pairs.get(i)?;
                    Some((best.photo.to_photo().apply(pair.photo)?, pair.map))
                })
                .collect();
            let measured = calibration::calibrate(&pose, &pairs, prior);
            tracing::debug!(?prior, ?measured, "focal length");
            measured.map(|c| c.nadir_map)
        };
        let nadir_map = match nadir_map {
            Some(at) => at,
            None => {
                let nadir = geom
                    .camera
                    .nadir_pixel(&geom.attitude, geom.altitude)
                    .ok_or_else(|| {
                        NoFixReason::DegenerateGeometry("no ground below the camera".into())
                    })?;
                photo_to_map
                    .apply(Point2::new(nadir.x, nadir.y))
                    .ok_or_else(|| {
                        NoFixReason::DegenerateGeometry("nadir maps to infinity".into())
                    })?
            }
        };
        self.index.levels[photo.level]
            .georef
            .to_latlon(crate::map::MapPx {
                x: nadir_map.x,
                y: nadir_map.y,
            })
            .ok_or(NoFixReason::OutOfMap)
    }

    /// The error estimate (match residuals, attitude, map georeference, the localizability of
    /// the map where the fix is) and the confidence (support and distinctiveness), refused
    /// below the confidence bar.
    fn quality(
        &self,
        photo: &Photo,
        fit: &HomographyFit,
        found: usize,
        second: usize,
        position: LatLon,
    ) -> Result<(Metres, f64), NoFixReason> {
        let p = &self.params;
        let gsd = self.index.levels[photo.level].gsd().0;
        let n = fit.inliers.len();
        let match_sigma = gsd * fit.rms_residual_px * (8.0 / n as f64).sqrt();
        let attitude_sigma = photo.geom.altitude.0 * p.attitude_sigma_deg.to_radians().tan();
        let error = (match_sigma.powi(2) + attitude_sigma.powi(2) + p.map_sigma_m.powi(2)).sqrt();
        // Only the estimate: the confidence bar decides fix or no-fix, and a poor cell's
        // photo that passes it is still a fix, just a less certain one.
        let error = error * p.cell_error_factor(self.index.localizability.class_at(position));
        // Support counts the judged model's inliers when its refinement (the photo
        // re-normalised at the heading and scale found, matched around the place) found more
        // than the search: chance inliers there are as few as a prior's region gives.
        let supported = n.max(found);
        let support = 1.0 / (1.0 + (-(supported as f64 - p.half_confidence_inliers) / 6.0).exp());
        let distinct = 1.0 - second as f64 / found as f64;
        let confidence = support * distinct;
        if confidence < p.min_confidence {
            return Err(NoFixReason::LowConfidence { confidence });
        }
        Ok((Metres(error), confidence))
    }
}

/// What localizing a photo records besides its answer.
#[derive(Default)]
struct Trace {
    times: StageTimes,
    /// See [`Outcome::shortlist`].
    shortlist: Vec<Area>,
}

/// Pixels of a normalised photo: what its extraction costs.
fn pixels(photo: &NormalisedPhoto) -> f64 {
    let (w, h) = photo.image.dimensions();
    f64::from(w) * f64::from(h)
}

/// The ground resolution a photo's pyramid level is chosen by: its own at the nadir, or
/// that of its [`MATCHED_WIDTH_PX`]-wide twin when it is wider.
fn level_resolution(camera: &crate::camera::Camera, altitude: Metres) -> Metres {
    let wider = (f64::from(camera.width) / MATCHED_WIDTH_PX).max(1.0);
    Metres(camera.nadir_gsd(altitude).0 * wider)
}

/// A model's relative change of scale across the normalised photo's diagonal.
fn perspective(photo: &NormalisedPhoto, shape: &HomographyShape) -> f64 {
    let (w, h) = photo.image.dimensions();
    shape.perspective * f64::from(w).hypot(f64::from(h)) / PERSPECTIVE_REFERENCE_PX
}

/// The full photo-pixel -> mosaic-pixel homography of an attempt (identity when it has no model).
fn photo_to_map(a: &Attempt) -> Homography {
    let h = a
        .fit
        .as_ref()
        .map_or_else(Homography::identity, |f| f.homography);
    Homography::new(h.matrix() * a.photo.from_photo().matrix())
}

/// Heading of the photo's up direction in the map (north-up mosaic), clockwise from north.
fn recovered_heading(photo_to_map: &Homography, centre: Point2<f64>) -> Option<Heading> {
    let a = photo_to_map.apply(centre)?;
    let b = photo_to_map.apply(centre - nalgebra::Vector2::new(0.0, 20.0))?;
    let d = b - a;
    Heading::from_degrees(d.x.atan2(-d.y).to_degrees())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_fair_and_poor_cells_raise_the_error_estimate() {
        let p = LocalizerParams::default();
        assert_eq!(p.cell_error_factor(CellClass::Good), 1.0);
        assert_eq!(p.cell_error_factor(CellClass::NoImagery), 1.0);
        assert!(p.cell_error_factor(CellClass::Fair) > 1.0);
        assert!(p.cell_error_factor(CellClass::Poor) > p.cell_error_factor(CellClass::Fair));
    }

    #[test]
    fn a_photo_wider_than_640_px_chooses_its_level_as_its_640_px_twin() {
        let camera = |width, height| crate::camera::Camera {
            width,
            height,
            hfov_deg: 80.0,
        };
        let at = Metres(120.0);
        let small = level_resolution(&camera(640, 480), at);
        // 120 m, 80 deg: 201 m across 640 px.
        assert!((small.0 - 0.315).abs() < 0.001, "{small:?}");
        let huge = level_resolution(&camera(8000, 6000), at);
        assert!((huge.0 - small.0).abs() < 1e-9, "{huge:?}");
        // A narrower photo keeps its own, coarser resolution.
        let narrow = level_resolution(&camera(320, 240), at);
        assert!((narrow.0 - 2.0 * small.0).abs() < 1e-9, "{narrow:?}");
    }
}
