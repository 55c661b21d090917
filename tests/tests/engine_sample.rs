//! End-to-end tests of the localization engine on the bundled sample map (five WildNav tiles,
//! downscaled) with simulated drone photos and the two real WildNav photos. Real ONNX Runtime,
//! real models, real JPEG/PNG files; nothing mocked.

use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

use image::{GrayImage, Luma, RgbImage};
use wildfix_dataset::{read_photo_metadata, PhotoMeta};
use wildfix_engine::batch::{self, BatchOptions, Localized};
use wildfix_engine::engine::{self, EngineConfig, MethodKind};
use wildfix_engine::localizer::{Cancel, Localizer, PhotoRequest};
use wildfix_engine::map::{Map, MapSpec};
use wildfix_engine::tracking::{Tracker, TrackerParams};
use wildfix_engine::{EngineError, NoFixReason};
use wildfix_geo::Prior;
use wildfix_geo::{LatLon, Metres};
use wildfix_sim::{simulate, SimConfig, SimPhoto, METADATA_FILE};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn sample_map() -> PathBuf {
    repo().join("data/sample/map/map.csv")
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("wildfix-e2e-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// One localizer for the whole test binary: the map index is built once, as `build-map` would.
fn localizer() -> &'static Localizer {
    static L: OnceLock<Localizer> = OnceLock::new();
    L.get_or_init(|| {
        wildfix_engine::onnx::init_runtime()
            .expect("ONNX Runtime must be installed by scripts/setup-onnxruntime.sh");
        engine::build(&EngineConfig::new(sample_map()), |_, _| {}).expect("sample engine")
    })
}

/// A simulated flight over the sample map, rendered once per test binary and configuration.
fn flight(name: &str, cfg: SimConfig) -> (PathBuf, Vec<SimPhoto>) {
    flight_over(&sample_map(), name, cfg)
}

/// A simulated flight over the map `map_csv`.
fn flight_over(map_csv: &Path, name: &str, cfg: SimConfig) -> (PathBuf, Vec<SimPhoto>) {
    let dir = tmp(name);
    let map = Map::from_csv(map_csv).unwrap();
    let photos = simulate(&map, &cfg, &dir, |_| {}).unwrap();
    (dir, photos)
}

fn run(dir: &Path, options: BatchOptions) -> (Vec<PhotoMeta>, Vec<Localized>) {
    let metas = read_photo_metadata(&dir.join(METADATA_FILE)).unwrap();
    let rows = batch::run(localizer(), &metas, dir, options, |_| {});
    (metas, rows)
}

/// Localizable photos within 50 m (share), MAE of those, and fixes >= 50 m off.
fn score(photos: &[SimPhoto], rows: &[Localized]) -> (f64, f64, usize) {
    let mut within = Vec::new();
    let mut wrong = 0;
    for (p, r) in photos.iter().zip(rows) {
        match r.to_row().error_m() {
            Some(e) if e >= 50.0 => wrong += 1,
            Some(e) if p.localizable => within.push(e),
            _ => {}
        }
    }
    let localizable = photos.iter().filter(|p| p.localizable).count().max(1);
    let mae = within.iter().sum::<f64>() / within.len().max(1) as f64;
    (within.len() as f64 / localizable as f64, mae, wrong)
}

#[test]
fn simulated_photos_are_localized_to_metres_and_never_wrongly() {
    let cfg = SimConfig {
        count: 24,
        seed: 11,
        out_of_map_fraction: 0.15,
        ..SimConfig::default()
    };
    let (dir, photos) = flight("independent", cfg);
    let (_, rows) = run(&dir, BatchOptions::default());
    let (share, mae, wrong) = score(&photos, &rows);
    for (p, r) in photos.iter().zip(&rows) {
        eprintln!(
            "{} localizable={} {:?} err={:?}",
            p.file,
            p.localizable,
            r.outcome.result.as_ref().err(),
            r.to_row().error_m()
        );
    }
    assert_eq!(wrong, 0, "no fix may be 50 m or more off");
    assert!(
        share >= 0.95,
        "localized {:.0}% of localizable photos",
        share * 100.0
    );
    assert!(mae <= 5.0, "MAE {mae:.2} m");
    // Photos over holes or outside the map end as no-fix, with a reason.
    for (p, r) in photos.iter().zip(&rows) {
        if !p.localizable {
            assert!(
                r.outcome.result.is_err(),
                "{} is off the map but got a fix",
                p.file
            );
        }
    }
}

#[test]
fn tracking_a_flight_uses_the_previous_fix() {
    let cfg = SimConfig {
        count: 12,
        seed: 5,
        track: true,
        out_of_map_fraction: 0.0,
        ..SimConfig::default()
    };
    let (dir, photos) = flight("track", cfg);
    let (_, rows) = run(
        &dir,
        BatchOptions {
            track: true,
            ..BatchOptions::default()
        },
    );
    let (share, mae, wrong) = score(&photos, &rows);
    assert_eq!(wrong, 0);
    assert!(share >= 0.9, "tracked {:.0}%", share * 100.0);
    assert!(mae <= 5.0, "MAE {mae:.2} m");
}

fn real_rows(blank_truth: bool) -> Vec<Localized> {
    let dir = repo().join("data/sample/real");
    let mut metas = read_photo_metadata(&dir.join("photo_metadata.csv")).unwrap();
    let truth: Vec<_> = metas.iter().map(|m| m.truth).collect();
    if blank_truth {
        metas.iter_mut().for_each(|m| m.truth = None);
    }
    let mut rows = batch::run(localizer(), &metas, &dir, BatchOptions::default(), |_| {});
    rows.iter_mut().zip(truth).for_each(|(r, t)| r.truth = t);
    rows
}

#[test]
fn real_wildnav_photos_within_ten_metres() {
    for row in real_rows(false) {
        let err = row
            .to_row()
            .error_m()
            .unwrap_or_else(|| panic!("{}: {:?}", row.filename, row.outcome.result));
        assert!(err < 10.0, "{}: {err:.1} m", row.filename);
    }
}

#[test]
fn the_deadline_ends_the_search_with_its_reason() {
    let dir = repo().join("data/sample/real");
    let metas = read_photo_metadata(&dir.join("photo_metadata.csv")).unwrap();
    // No time at all: not one attempt is made, and the reason says so.
    let none = BatchOptions {
        deadline: Some(std::time::Duration::ZERO),
        ..BatchOptions::default()
    };
    for row in batch::run(localizer(), &metas, &dir, none, |_| {}) {
        assert_eq!(
            row.outcome.result,
            Err(NoFixReason::Deadline { attempts: 0 }),
            "{}",
            row.filename
        );
    }
    // A budget the search does not need changes nothing.
    let ample = BatchOptions {
        deadline: Some(std::time::Duration::from_secs(600)),
        ..BatchOptions::default()
    };
    let with = batch::run(localizer(), &metas, &dir, ample, |_| {});
    let without = batch::run(localizer(), &metas, &dir, BatchOptions::default(), |_| {});
    for (a, b) in with.iter().zip(&without) {
        assert_eq!(a.outcome.result, b.outcome.result, "{}", a.filename);
    }
}

#[test]
fn a_cancelled_request_is_not_run_and_says_so() {
    let dir = repo().join("data/sample/real");
    let metas = read_photo_metadata(&dir.join("photo_metadata.csv")).unwrap();
    let bytes = std::fs::read(dir.join(&metas[0].filename)).unwrap();
    let cancel = Cancel::default();
    let request = PhotoRequest {
        cancel: cancel.clone(),
        ..PhotoRequest::from_meta(&metas[0], bytes)
    };
    // The same flag raised through a clone, before the search starts: not even decoded.
    cancel.cancel();
    let out = localizer().localize(&request);
    assert_eq!(out.result, Err(NoFixReason::Cancelled { attempts: 0 }));
    assert_eq!(out.times.decode, std::time::Duration::ZERO);
    // A fresh flag is not raised: the photo is fixed as usual.
    let out = localizer().localize(&PhotoRequest {
        cancel: Cancel::default(),
        ..request
    });
    assert!(out.result.is_ok(), "{:?}", out.result);
}

#[test]
fn ground_truth_never_influences_the_estimate() {
    let with = real_rows(false);
    let without = real_rows(true);
    for (a, b) in with.iter().zip(&without) {
        assert_eq!(a.outcome.result, b.outcome.result, "{}", a.filename);
    }
}

#[test]
fn prior_outside_the_map_and_unknown_heading() {
    let dir = repo().join("data/sample/real");
    let metas = read_photo_metadata(&dir.join("photo_metadata.csv")).unwrap();
    let bytes = std::fs::read(dir.join(&metas[0].filename)).unwrap();
    let base = PhotoRequest::from_meta(&metas[0], bytes);

    let far = Prior {
        centre: LatLon::new(60.5, 22.6).unwrap(),
        radius: Metres(100.0),
    };
    let out = localizer().localize(&PhotoRequest {
        prior: Some(far),
        ..base.clone()
    });
    assert_eq!(out.result, Err(NoFixReason::OutOfMap));

    // A prior around the truth restricts the search and still finds it.
    let near = Prior {
        centre: metas[0].truth.unwrap(),
        radius: Metres(60.0),
    };
    let fix = localizer()
        .localize(&PhotoRequest {
            prior: Some(near),
            ..base.clone()
        })
        .result
        .unwrap();
    assert!(fix.position.haversine(metas[0].truth.unwrap()).0 < 10.0);

    // No compass at all: the heading is searched, and the answer is a fix or a reasoned no-fix.
    let out = localizer().localize(&PhotoRequest {
        yaw_deg: None,
        ..base
    });
    if let Ok(fix) = out.result {
        assert!(fix.position.haversine(metas[0].truth.unwrap()).0 < 10.0);
    }
}

fn jpeg(img: &RgbImage) -> Vec<u8> {
    let mut out = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 90)
        .encode_image(img)
        .unwrap();
    out
}

#[test]
fn bad_photos_end_as_reasoned_no_fixes() {
    let request = |bytes: Vec<u8>| PhotoRequest {
        bytes,
        altitude: Some(120.0),
        yaw_deg: Some(10.0),
        pitch_deg: Some(-90.0),
        roll_deg: Some(0.0),
        hfov_deg: None,
        prior: None,
        ..PhotoRequest::default()
    };
    let l = localizer();
    // Corrupt JPEG: a valid header cut short.
    let mut bytes = jpeg(&RgbImage::from_pixel(64, 48, image::Rgb([90, 120, 60])));
    bytes.truncate(bytes.len() / 3);
    assert!(matches!(
        l.localize(&request(bytes)).result,
        Err(NoFixReason::UnreadableImage(_))
    ));
    assert!(matches!(
        l.localize(&request(b"not an image".to_vec())).result,
        Err(NoFixReason::UnreadableImage(_))
    ));
    // Textureless photo (fog, water, a snow field).
    let flat = jpeg(&RgbImage::from_pixel(640, 480, image::Rgb([128, 128, 128])));
    let out = l.localize(&request(flat.clone())).result;
    assert!(
        matches!(out, Err(NoFixReason::NoFeatures { .. })),
        "{out:?}"
    );
    // Missing or NaN altitude cannot be normalised.
    for altitude in [None, Some(f64::NAN)] {
        let out = l
            .localize(&PhotoRequest {
                altitude,
                ..request(flat.clone())
            })
            .result;
        assert!(
            matches!(out, Err(NoFixReason::InvalidMetadata(_))),
            "{altitude:?}: {out:?}"
        );
    }
    // Altitude and field of view beyond any level: a reasoned refusal from the header alone.
    let out = l
        .localize(&PhotoRequest {
            altitude: Some(5000.0),
            hfov_deg: Some(140.0),
            ..request(flat.clone())
        })
        .result;
    assert!(
        matches!(&out, Err(NoFixReason::InvalidMetadata(why)) if why.contains("MP matched")),
        "{out:?}"
    );
    // NaN heading is treated as unknown, never as a number.
    let out = l
        .localize(&PhotoRequest {
            yaw_deg: Some(f64::NAN),
            ..request(flat)
        })
        .result;
    assert!(out.is_err());
    // Random texture that is nowhere on the map: no fix.
    let mut noise = GrayImage::new(640, 480);
    let mut state = 12345u32;
    for p in noise.pixels_mut() {
        state = state.wrapping_mul(1_103_515_245).wrapping_add(12345);
        *p = Luma([(state >> 24) as u8]);
    }
    let noise = image::DynamicImage::ImageLuma8(noise).to_rgb8();
    assert!(l.localize(&request(jpeg(&noise))).result.is_err());
}

/// Tilted views (pitch up to 15 deg, roll up to 10), a field of view of 65-84 deg that the
/// metadata does not give and altitudes reported up to 15% off, each on its own and together:
/// fixed or refused, never wrong.
#[test]
fn tilted_views_wrong_field_of_view_and_wrong_altitude() {
    let base = SimConfig {
        count: 10,
        out_of_map_fraction: 0.0,
        altitude_error_frac: 0.0,
        pitch_jitter_deg: 0.0,
        roll_jitter_deg: 0.0,
        ..SimConfig::default()
    };
    let cases = [
        (
            "tilt",
            SimConfig {
                pitch_jitter_deg: 15.0,
                roll_jitter_deg: 10.0,
                ..base.clone()
            },
        ),
        (
            "fov",
            SimConfig {
                hfov_range_deg: Some((65.0, 84.0)),
                report_hfov: false,
                ..base.clone()
            },
        ),
        (
            "altitude",
            SimConfig {
                altitude_error_frac: 0.15,
                ..base.clone()
            },
        ),
        (
            "all",
            SimConfig {
                pitch_jitter_deg: 15.0,
                roll_jitter_deg: 10.0,
                hfov_range_deg: Some((65.0, 84.0)),
                report_hfov: false,
                altitude_error_frac: 0.15,
                ..base.clone()
            },
        ),
    ];
    for (seed, (name, cfg)) in cases.into_iter().enumerate() {
        let (dir, photos) = flight(
            &format!("hard-{name}"),
            SimConfig {
                seed: 40 + seed as u64,
                ..cfg
            },
        );
        let (_, rows) = run(&dir, BatchOptions::default());
        let (share, mae, wrong) = score(&photos, &rows);
        eprintln!("{name}: {:.0}% fixed, MAE {mae:.2} m", share * 100.0);
        assert_eq!(wrong, 0, "{name}: no fix may be 50 m or more off");
        assert!(share >= 0.7, "{name}: fixed {:.0}%", share * 100.0);
        assert!(mae <= 5.0, "{name}: MAE {mae:.2} m");
    }
}

/// From 260 m the sample map's photos are matched at its 0.7 m/px level, which is small
/// enough to carry turned copies (`Level::turns`): there the search makes one attempt at the
/// compass heading, so a compass 30 or 45 deg off in either direction is resolved inside that
/// one match, or not at all.
#[test]
fn a_compass_off_by_up_to_45_deg_is_resolved_in_one_match_at_a_small_level() {
    let level = localizer()
        .index()
        .levels
        .iter()
        .position(|l| (l.gsd().0 - 0.7).abs() < 1e-6)
        .expect("a 0.7 m/px level");
    assert_eq!(
        localizer().index().levels[level].turns.len(),
        6,
        "the 0.7 m/px level carries its turned copies"
    );
    for (i, bias) in [30.0, -30.0, 45.0, -45.0].into_iter().enumerate() {
        let (dir, photos) = flight(
            &format!("compass{i}"),
            SimConfig {
                count: 3,
                seed: 3 + i as u64,
                altitude_m: 260.0,
                altitude_jitter_m: 10.0,
                heading_bias_deg: bias,
                heading_noise_deg: 0.0,
                min_localizable_share: 0.4,
                out_of_map_fraction: 0.0,
                ..SimConfig::default()
            },
        );
        let (_, rows) = run(&dir, BatchOptions::default());
        for (p, r) in photos.iter().zip(&rows) {
            let fix = r
                .outcome
                .result
                .as_ref()
                .unwrap_or_else(|e| panic!("{bias}: {e}"));
            let off = fix.position.offset_to(p.position);
            assert!(off.east.0.hypot(off.north.0) < 10.0, "{bias}: {off:?}");
            // The heading found is the true one, not the compass's.
            let heading_error = fix.heading.difference(p.true_yaw).abs();
            assert!(
                heading_error < 5.0,
                "{bias}: heading {heading_error} deg off"
            );
        }
    }
}

/// Without a compass, a small level's turned copies (+-45 deg) make headings 90 deg apart
/// enough: whatever way the drone faces, one try is within 45 deg of it.
#[test]
fn without_a_compass_a_photo_at_a_small_level_is_found_whatever_its_heading() {
    let (dir, photos) = flight(
        "no-compass",
        SimConfig {
            count: 6,
            seed: 21,
            altitude_m: 260.0,
            altitude_jitter_m: 10.0,
            min_localizable_share: 0.4,
            out_of_map_fraction: 0.0,
            ..SimConfig::default()
        },
    );
    // Among them a drone facing 41 deg from its nearest try.
    let widest = photos
        .iter()
        .map(|p| {
            let d = p.true_yaw.degrees().rem_euclid(90.0);
            d.min(90.0 - d)
        })
        .fold(0.0, f64::max);
    assert!(
        widest > 30.0,
        "the flight tests a heading {widest:.0} deg from a try at most"
    );
    let metas = read_photo_metadata(&dir.join(METADATA_FILE)).unwrap();
    for (p, meta) in photos.iter().zip(&metas) {
        let bytes = std::fs::read(dir.join(&meta.filename)).unwrap();
        let request = PhotoRequest {
            yaw_deg: None,
            ..PhotoRequest::from_meta(meta, bytes)
        };
        let yaw = p.true_yaw.degrees();
        let fix = localizer()
            .localize(&request)
            .result
            .unwrap_or_else(|e| panic!("heading {yaw:.0}: {e}"));
        let off = fix.position.offset_to(p.position);
        assert!(
            off.east.0.hypot(off.north.0) < 10.0,
            "heading {yaw:.0}: {off:?}"
        );
        let heading_error = fix.heading.difference(p.true_yaw).abs();
        assert!(
            heading_error < 5.0,
            "heading {yaw:.0}: {heading_error} deg off"
        );
    }
}

/// A simulated photo of the sample map and its request (truth dropped).
fn one_photo(name: &str, cfg: SimConfig) -> (SimPhoto, PhotoRequest) {
    let (dir, photos) = flight(name, cfg);
    let metas = read_photo_metadata(&dir.join(METADATA_FILE)).unwrap();
    let bytes = std::fs::read(dir.join(&metas[0].filename)).unwrap();
    (photos[0].clone(), PhotoRequest::from_meta(&metas[0], bytes))
}

#[test]
fn a_1000_m_claim_and_a_48_mp_jpeg_are_answered() {
    let cfg = SimConfig {
        count: 1,
        seed: 21,
        out_of_map_fraction: 0.0,
        ..SimConfig::default()
    };
    let (photo, request) = one_photo("huge", cfg);
    let l = localizer();
    // The same view as an 8000x6000 JPEG: decoded at 1/8 in the DCT, and still fixed.
    let small = image::load_from_memory(&request.bytes).unwrap().to_rgb8();
    let big = image::imageops::resize(&small, 8000, 6000, image::imageops::FilterType::Triangle);
    let fix = l
        .localize(&PhotoRequest {
            bytes: jpeg(&big),
            ..request.clone()
        })
        .result
        .expect("the 48 MP photo is fixed");
    let error = fix.position.offset_to(photo.position);
    assert!(error.east.0.hypot(error.north.0) < 5.0, "{error:?}");
    // 1000 m and 100 deg: matched at the coarsest level (2.8 m/px, where the sample map is a
    // few hundred pixels), so a fix or a reasoned no-fix, never a refusal for size.
    let out = l
        .localize(&PhotoRequest {
            altitude: Some(1000.0),
            hfov_deg: Some(100.0),
            ..request
        })
        .result;
    assert!(
        !matches!(&out, Err(NoFixReason::InvalidMetadata(_))),
        "{out:?}"
    );
}

#[test]
fn broken_maps_are_errors_naming_the_file() {
    let dir = tmp("badmap");
    std::fs::write(
        dir.join("map.csv"),
        "Filename,a,b,c,d\nmissing.png,60.4039,22.4604,60.4024,22.4640\n",
    )
    .unwrap();
    let err = engine::build(&EngineConfig::new(dir.join("map.csv")), |_, _| {})
        .err()
        .expect("missing tile");
    assert!(err.to_string().contains("missing.png"), "{err}");
    std::fs::write(dir.join("corrupt.png"), b"\x89PNG\r\n\x1a\n garbage").unwrap();
    std::fs::write(
        dir.join("map.csv"),
        "Filename,a,b,c,d\ncorrupt.png,60.4039,22.4604,60.4024,22.4640\n",
    )
    .unwrap();
    let err = engine::build(&EngineConfig::new(dir.join("map.csv")), |_, _| {})
        .err()
        .expect("corrupt tile");
    assert!(matches!(err, EngineError::Image { .. }), "{err}");
}

#[test]
fn map_cache_round_trip_and_stale_cache() {
    let dir = tmp("cache");
    let extractor = engine::extractor(Default::default()).unwrap();
    let index = engine::build_index(
        &MapSpec::path(sample_map()),
        extractor.as_ref(),
        Default::default(),
        |_, _| {},
    )
    .unwrap();
    let path = dir.join("sample.wfx");
    index.save(&path).unwrap();
    let from_cache = engine::build(&EngineConfig::new(&path), |_, _| {}).unwrap();
    assert_eq!(from_cache.index().keypoints(), index.keypoints());
    // Same answer from the cache as from a fresh build.
    let rows_cache = {
        let real = repo().join("data/sample/real");
        let metas = read_photo_metadata(&real.join("photo_metadata.csv")).unwrap();
        batch::run(&from_cache, &metas, &real, BatchOptions::default(), |_| {})
    };
    for (a, b) in rows_cache.iter().zip(real_rows(false)) {
        assert_eq!(a.outcome.result, b.outcome.result);
    }
    // A truncated cache is refused with a reason.
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
    let err = engine::build(&EngineConfig::new(&path), |_, _| {})
        .err()
        .expect("corrupt cache");
    assert!(matches!(err, EngineError::Cache { .. }), "{err}");
}

#[test]
fn template_baseline_runs_through_the_same_pipeline() {
    let config = EngineConfig {
        method: MethodKind::Template,
        ..EngineConfig::new(sample_map())
    };
    let template = Arc::new(engine::build(&config, |_, _| {}).unwrap());
    assert_eq!(template.method_name(), "template-ncc");
    let cfg = SimConfig {
        count: 4,
        seed: 3,
        out_of_map_fraction: 0.0,
        heading_bias_deg: 0.0,
        ..SimConfig::default()
    };
    let (dir, photos) = flight("template", cfg);
    let metas = read_photo_metadata(&dir.join(METADATA_FILE)).unwrap();
    let rows = batch::run(&template, &metas, &dir, BatchOptions::default(), |_| {});
    assert_eq!(rows.len(), photos.len());
    // The baseline may miss photos, but every answer is a fix or a reasoned no-fix, and its
    // fixes pass the same checks.
    for r in &rows {
        if let Some(e) = r.to_row().error_m() {
            assert!(e < 50.0, "{}: template fix {e:.0} m off", r.filename);
        }
    }
}

/// The sample map with two mirrored copies beside it (three times its area): its `map.csv`
/// and its localizer, built once.
fn mirrored() -> &'static (PathBuf, Localizer) {
    static L: OnceLock<(PathBuf, Localizer)> = OnceLock::new();
    L.get_or_init(|| {
        localizer();
        let map = Map::from_csv(&sample_map()).unwrap();
        let csv = wildfix_sim::mirror::write_mirrored_map(
            map.tile_set().unwrap(),
            3,
            &tmp("mirrored-map"),
        )
        .unwrap();
        let engine = engine::build(&EngineConfig::new(&csv), |_, _| {}).expect("mirrored engine");
        (csv, engine)
    })
}

#[test]
fn on_a_map_with_mirrored_copies_the_true_place_is_found_never_a_copy() {
    let big = &mirrored().1;
    let retrieval = big.index().retrieval.as_ref().expect("a retrieval index");
    let one = localizer().index().retrieval.as_ref().unwrap();
    assert!(retrieval.levels[0].windows() > 2 * one.levels[0].windows());
    let cfg = SimConfig {
        count: 12,
        seed: 21,
        out_of_map_fraction: 0.0,
        ..SimConfig::default()
    };
    let (dir, photos) = flight("mirrored-photos", cfg);
    let metas = read_photo_metadata(&dir.join(METADATA_FILE)).unwrap();
    let rows = batch::run(big, &metas, &dir, BatchOptions::default(), |_| {});
    let (share, mae, wrong) = score(&photos, &rows);
    assert_eq!(wrong, 0, "a fix 50 m or more off: on a mirror copy");
    assert!(share >= 0.8, "localized {:.0}%", share * 100.0);
    assert!(mae <= 5.0, "MAE {mae:.2} m");
    // The searches matched the windows retrieval chose, and those held the true place.
    let mut shortlisted = 0;
    for (p, r) in photos.iter().zip(&rows) {
        if r.outcome.result.is_ok() && !r.outcome.shortlist.is_empty() {
            shortlisted += 1;
            assert!(
                r.outcome.shortlist.iter().any(|a| a.contains(p.position)),
                "{}: fixed, but not in a shortlisted window",
                p.file
            );
        }
    }
    assert!(
        shortlisted >= photos.len() / 2,
        "{shortlisted} searches used the shortlist"
    );
}

#[test]
fn after_a_jump_the_tracker_falls_back_to_retrieval_and_keeps_fixing() {
    let track = |seed| SimConfig {
        count: 5,
        seed,
        track: true,
        out_of_map_fraction: 0.0,
        ..SimConfig::default()
    };
    // Flights over the mirrored map, so that the jump can be far: a copy is imagery like any
    // other there (its twin, the other copy, is rotated 180 deg: the compass tells them apart).
    let (csv, big) = mirrored();
    let a = flight_over(csv, "jump-a", track(5));
    let end = a.1.last().unwrap().position;
    // The first seed whose flight starts beyond where the prior could reach.
    let b = (9..60)
        .map(|seed| flight_over(csv, &format!("jump-b{seed}"), track(seed)))
        .find(|b| end.haversine(b.1[0].position).0 > 400.0)
        .expect("a flight starting 400 m away");
    let mut tracker = Tracker::new(TrackerParams::default());
    let mut t = 0.0;
    let mut outcomes = Vec::new();
    for (dir, photos) in [&a, &b] {
        let metas = read_photo_metadata(&dir.join(METADATA_FILE)).unwrap();
        for (meta, photo) in metas.iter().zip(photos) {
            let bytes = std::fs::read(dir.join(&meta.filename)).unwrap();
            t += 1.0;
            let outcome = tracker.localize(big, &PhotoRequest::from_meta(meta, bytes), t);
            outcomes.push((photo.clone(), outcome));
        }
    }
    let fixed = |(p, o): &(SimPhoto, wildfix_engine::Outcome)| {
        o.result
            .as_ref()
            .is_ok_and(|f| f.position.haversine(p.position).0 < 50.0)
    };
    // The first frame after the jump: its prior (the last fix) fails; the search without it
    // went through retrieval, and found the new place.
    let (photo, jumped) = &outcomes[a.1.len()];
    assert!(fixed(&outcomes[a.1.len()]), "{:?}", jumped.result);
    assert!(jumped.shortlist.iter().any(|w| w.contains(photo.position)));
    // The frames after it are tracked again: fixed around the new place, no search.
    let after = &outcomes[a.1.len() + 1..];
    assert!(after.iter().filter(|o| fixed(o)).count() >= after.len() - 1);
    assert!(after.iter().filter(|(_, o)| o.shortlist.is_empty()).count() >= after.len() - 1);
}
