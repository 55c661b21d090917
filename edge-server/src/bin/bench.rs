//! Engine benchmark: per-stage latency and accuracy on simulated photos, with and without a
//! position prior, map-cache load time, peak memory, and the same photos in WildNav's
//! exhaustive per-tile mode (tile features recomputed for every photo) for the speed ratio.
//! On the hard set (`--set hard`), recall per condition (tilt, unreported field of view,
//! altitude error, haze, cloud, season, canopy parallax, altitude band). On both, the photos
//! by the localizability class of the map cell under their true position.
//!
//! `cargo run --release -p edge-server --bin bench -- --map ../shared/data/wildnav/map/map.csv`

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use clap::Parser;
use wildfix_dataset::summary::{percentile, sorted};
use wildfix_dataset::{read_photo_metadata, PhotoMeta, ResultRow, Summary};
use wildfix_engine::batch::{self, BatchOptions, Localized};
use wildfix_engine::engine::{self, EngineConfig, MatcherKind, MethodKind};
use wildfix_engine::localizability::{CellClass, Coverage, Localizability};
use wildfix_engine::localizer::{Localizer, LocalizerParams, PhotoRequest};
use wildfix_engine::map::{Map, MapSpec, Source, TileSet};
use wildfix_engine::map_index::{levels_for, IndexParams, MapIndex};
use wildfix_engine::method::DeepFeatures;
use wildfix_engine::photo::DEFAULT_HFOV_DEG;
use wildfix_engine::retrieval::lookup_work;
use wildfix_engine::{EngineError, Outcome, StageTimes};
use wildfix_geo::Prior;
use wildfix_geo::{EastNorth, Fix, LatLon, Metres};
use wildfix_sim::{simulate, Preset, SimConfig, SimPhoto, METADATA_FILE};

#[derive(Parser)]
struct Args {
    /// Log lines as `text` or `json` (one object per line).
    #[arg(long, default_value_t)]
    log_format: wildfix_net::LogFormat,
    /// Map to benchmark on.
    #[arg(long, default_value = "data/sample/map/map.csv")]
    map: PathBuf,
    /// Simulated photos.
    #[arg(long, default_value_t = 30)]
    count: usize,
    /// Photos also run in WildNav's exhaustive per-tile mode (slow).
    #[arg(long, default_value_t = 5)]
    exhaustive: usize,
    /// Photos also run through the template-matching baseline and with LighterGlue refinement.
    #[arg(long, default_value_t = 5)]
    methods: usize,
    /// Random seed of the simulated flight.
    #[arg(long, default_value_t = 42)]
    seed: u64,
    /// Prior radius for the with-prior run, metres (centred 20 m off the truth).
    #[arg(long, default_value_t = 50.0)]
    prior_radius_m: f64,
    /// Photos also located by WildNav's method with OpenCV SIFT (every tile described and
    /// matched afresh for each photo; scripts/sift_baseline.py, installed by
    /// scripts/setup-sift-baseline.sh), for the speed ratio measured in the same run.
    #[arg(long, default_value_t = 0)]
    sift: usize,
    /// Simulated set(s) to run, each with every table.
    #[arg(long, value_enum, default_value_t = Sets::Easy)]
    set: Sets,
    /// Map-scale benchmark: the set's photos without a prior against maps this many times
    /// the map's area (the map plus mirrored copies), e.g. `1,3,9`; none by default.
    #[arg(long, value_delimiter = ',')]
    scales: Vec<usize>,
    /// In the map-scale benchmark, also match every photo against the whole map (no
    /// retrieval) at each scale, for the cost retrieval saves.
    #[arg(long)]
    scale_baseline: bool,
    /// Photo footprints' worth of map keypoints a photo without a prior is matched against
    /// (the retrieval shortlist).
    #[arg(long, default_value_t = LocalizerParams::default().shortlist_footprints)]
    shortlist_footprints: f64,
}

/// The `--set` choices.
#[derive(Clone, Copy, clap::ValueEnum)]
enum Sets {
    /// The easy set (the simulator's default).
    Easy,
    /// The hard set of issue 9, with the per-condition table.
    Hard,
    /// Both, easy first.
    Both,
}

impl Sets {
    fn presets(self) -> &'static [Preset] {
        match self {
            Self::Easy => &[Preset::Easy],
            Self::Hard => &[Preset::Hard],
            Self::Both => Preset::ALL,
        }
    }
}

/// A condition bucket of the per-condition table: its name and which photos it holds.
type Bucket = (&'static str, fn(&SimPhoto) -> bool);

/// The per-condition table's buckets; a photo is in every bucket it matches.
const BUCKETS: [Bucket; 11] = [
    ("all photos", |_| true),
    ("tilt > 8 deg", |p| {
        (p.gimbal_pitch_deg + 90.0)
            .abs()
            .max(p.gimbal_roll_deg.abs())
            > 8.0
    }),
    ("FOV unknown, > 5 deg off the engine's default", |p| {
        !p.hfov_reported && (p.hfov_deg - DEFAULT_HFOV_DEG).abs() > 5.0
    }),
    ("reported altitude > 8% off", |p| {
        (p.reported_altitude.0 / p.true_altitude.0 - 1.0).abs() > 0.08
    }),
    ("haze", |p| p.conditions.haze > 0.0),
    ("thin cloud", |p| p.conditions.cloud > 0.0),
    ("season shift", |p| p.conditions.season > 0.0),
    ("canopy parallax > 10%", |p| {
        p.conditions.canopy_parallax > 0.1
    }),
    ("altitude < 150 m", |p| p.true_altitude.0 < 150.0),
    ("altitude 150-400 m", |p| {
        (150.0..400.0).contains(&p.true_altitude.0)
    }),
    ("altitude >= 400 m", |p| p.true_altitude.0 >= 400.0),
];

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

/// Percentile `p` (0..=100) of `values` in milliseconds; NaN when there are none.
fn p_ms(values: impl Iterator<Item = f64>, p: f64) -> f64 {
    percentile(&sorted(values), p).unwrap_or(f64::NAN)
}

/// The results rows of a run, for its summary table.
fn result_rows(rows: &[Localized]) -> Vec<ResultRow> {
    rows.iter().map(Localized::to_row).collect()
}

/// A memory figure of this process from `/proc/self/status` (`VmHWM` peak, `VmRSS` now), MiB.
fn status_mib(field: &str) -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let kb: f64 = status
        .lines()
        .find(|l| l.starts_with(field))?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()?;
    Some(kb / 1024.0)
}

/// Peak resident memory of this process (Linux `VmHWM`), MiB.
fn peak_rss_mib() -> Option<f64> {
    status_mib("VmHWM:")
}

/// Time and peak memory above the resident baseline of one localization: freed heap is
/// returned to the system and the peak reset first (Linux `clear_refs` 5), so the peak is
/// this photo's own working set.
fn measured(localizer: &Localizer, request: &PhotoRequest) -> (Outcome, f64, f64) {
    // SAFETY: malloc_trim only releases free heap pages; it touches no live allocation.
    unsafe {
        libc::malloc_trim(0);
    }
    let _ = std::fs::write("/proc/self/clear_refs", "5");
    let before = status_mib("VmRSS:").unwrap_or(f64::NAN);
    let outcome = localizer.localize(request);
    let peak = peak_rss_mib().unwrap_or(f64::NAN);
    (outcome, peak, peak - before)
}

/// Bounded work: a normal photo against the same one claiming 1000 m with a 100 deg lens,
/// and re-encoded as an 8000x6000 JPEG. Each is run three times; the median time and the
/// largest memory peak are printed.
fn bounded_work(
    localizer: &Localizer,
    request: &PhotoRequest,
    set: &str,
) -> Result<(), EngineError> {
    let photo = image::load_from_memory(&request.bytes)
        .map_err(|e| EngineError::Invalid(e.to_string()))?
        .to_rgb8();
    // The 144 MB raster is dropped before measuring: only the JPEG is the photo's.
    let jpeg = {
        let big =
            image::imageops::resize(&photo, 8000, 6000, image::imageops::FilterType::Triangle);
        let mut jpeg = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 90)
            .encode_image(&big)
            .map_err(|e| EngineError::Invalid(e.to_string()))?;
        jpeg
    };
    let cases = [
        ("normal photo", request.clone()),
        (
            "claims 1000 m, 100 deg",
            PhotoRequest {
                altitude: Some(1000.0),
                hfov_deg: Some(100.0),
                ..request.clone()
            },
        ),
        (
            "8000x6000 JPEG",
            PhotoRequest {
                bytes: jpeg,
                ..request.clone()
            },
        ),
    ];
    println!("\n## {set}: bounded work per photo (its first localizable photo, 3 runs each)");
    println!("| photo | bytes | time ms (median) | process peak MiB | of which above resident | answer |\n| --- | ---: | ---: | ---: | ---: | --- |");
    for (name, req) in cases {
        let runs: Vec<_> = (0..3).map(|_| measured(localizer, &req)).collect();
        let time = p_ms(runs.iter().map(|(o, _, _)| ms(o.times.total)), 50.0);
        let peak = runs.iter().map(|r| r.1).fold(f64::MIN, f64::max);
        let above = runs.iter().map(|r| r.2).fold(f64::MIN, f64::max);
        let answer = match &runs[0].0.result {
            Ok(fix) => format!("fix, {} inliers", fix.inliers),
            Err(why) => format!("no-fix: {why}"),
        };
        println!(
            "| {name} | {} | {time:.0} | {peak:.0} | {above:.0} | {answer} |",
            req.bytes.len()
        );
    }
    Ok(())
}

/// One photo as the SIFT baseline located it (a line of scripts/sift_baseline.py's output).
#[derive(serde::Deserialize)]
struct SiftRow {
    file: String,
    ms: f64,
    inliers: usize,
    lat: Option<f64>,
    lon: Option<f64>,
}

/// WildNav's method with OpenCV SIFT on the first `--sift` photos of the set, against this
/// engine's whole-map search on the same photos.
fn sift_baseline(
    args: &Args,
    dir: &Path,
    metas: &[PhotoMeta],
    ours: &[Localized],
    set: &str,
) -> Result<(), Box<dyn std::error::Error>> {
    let python = Path::new(".cache/venv-bench/bin/python");
    if !python.exists() {
        println!("\n## {set}: SIFT baseline skipped: run scripts/setup-sift-baseline.sh first");
        return Ok(());
    }
    let out = std::process::Command::new(python)
        .arg("scripts/sift_baseline.py")
        .arg("--map")
        .arg(&args.map)
        .arg("--photos")
        .arg(dir.join(METADATA_FILE))
        .arg("--count")
        .arg(args.sift.to_string())
        .output()?;
    if !out.status.success() {
        return Err(format!(
            "sift_baseline.py failed: {}",
            String::from_utf8_lossy(&out.stderr)
        )
        .into());
    }
    let mut rows = Vec::new();
    for line in String::from_utf8_lossy(&out.stdout).lines() {
        let r: SiftRow = serde_json::from_str(line)?;
        let truth = metas
            .iter()
            .find(|m| m.filename == r.file)
            .and_then(|m| m.truth);
        let position = match (r.lat, r.lon) {
            (Some(lat), Some(lon)) => LatLon::new(lat, lon).ok(),
            _ => None,
        };
        rows.push(ResultRow {
            filename: r.file,
            result: position
                .map(|position| Fix {
                    position,
                    error_estimate: Metres(f64::NAN),
                    confidence: 1.0,
                    heading: Default::default(),
                    inliers: r.inliers,
                })
                .ok_or_else(|| "no tile gave a homography".to_string()),
            latency: Duration::from_secs_f64(r.ms / 1e3),
            truth,
            captured_at: None,
            side: None,
        });
    }
    let theirs = p_ms(rows.iter().map(|r| ms(r.latency)), 50.0);
    let ours = p_ms(
        ours.iter()
            .take(rows.len())
            .map(|r| ms(r.outcome.times.total)),
        50.0,
    );
    println!(
        "\n## {set}: WildNav's method with OpenCV SIFT, every tile per photo ({} photos)\np50 {theirs:.0} ms per photo vs {ours:.0} ms here without a prior: {:.1}x faster",
        rows.len(),
        theirs / ours
    );
    println!("\n{}", Summary::from_rows(&rows));
    Ok(())
}

fn stage_table(title: &str, rows: &[Localized]) {
    let get = |f: fn(&StageTimes) -> Duration| -> (f64, f64) {
        let v = || rows.iter().map(|r| ms(f(&r.outcome.times)));
        (p_ms(v(), 50.0), p_ms(v(), 95.0))
    };
    println!("\n## {title} ({} photos)", rows.len());
    println!("| stage | p50 ms | p95 ms |\n| --- | ---: | ---: |");
    for (name, f) in [
        (
            "decode+normalise",
            (|t: &StageTimes| t.decode) as fn(&StageTimes) -> Duration,
        ),
        ("extract", |t| t.extract),
        ("retrieve", |t| t.retrieve),
        ("match", |t| t.matching),
        ("ransac+checks", |t| t.ransac),
        ("total", |t| t.total),
    ] {
        let (p50, p95) = get(f);
        println!("| {name} | {p50:.1} | {p95:.1} |");
    }
    println!("\n{}", Summary::from_rows(&result_rows(rows)));
}

/// Recall per condition bucket: localizable photos fixed within 50 m and their MAE, wrong
/// fixes (>= 50 m off) among all its photos, and the latency of all its photos.
fn condition_table(title: &str, sims: &[SimPhoto], rows: &[Localized]) {
    println!("\n## {title}: per condition");
    println!(
        "| condition | photos | localizable | fixed < 50 m | % | MAE m | wrong fixes | p50 ms | p95 ms |"
    );
    println!("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |");
    let num = |v: Option<f64>, decimals: usize| {
        v.map_or_else(|| "n/a".to_owned(), |x| format!("{x:.decimals$}"))
    };
    for (name, holds) in BUCKETS {
        let summary = |localizable_only: bool| {
            let picked: Vec<ResultRow> = sims
                .iter()
                .zip(rows)
                .filter(|(s, _)| holds(s) && (s.localizable || !localizable_only))
                .map(|(_, r)| r.to_row())
                .collect();
            Summary::from_rows(&picked)
        };
        let (every, judged) = (summary(false), summary(true));
        if every.total == 0 {
            continue;
        }
        println!(
            "| {name} | {} | {} | {} | {} | {} | {} | {} | {} |",
            every.total,
            judged.total,
            judged.localized,
            num(judged.localized_pct, 0),
            num(judged.mae_m, 2),
            every.wrong_fixes,
            num(every.latency_p50_ms, 0),
            num(every.latency_p95_ms, 0),
        );
    }
}

/// Photos this low see about the footprint a cell's score averages (150 m), higher ones see
/// beyond it.
const LOW_AGL_M: f64 = 100.0;

/// The photos by the localizability class of the cell under their true position: photos,
/// localizable ones fixed within 50 m (all, and those below [`LOW_AGL_M`]), the median error
/// and error estimate of the fixes, wrong fixes; then the correlation of the cell's score
/// with being fixed.
fn localizability_table(
    title: &str,
    layer: &Localizability,
    sims: &[SimPhoto],
    rows: &[Localized],
) {
    println!("\n## {title}: by the localizability of the cell under the true position");
    println!("| cell class | photos | localizable | fixed < 50 m | fix rate % | below {LOW_AGL_M} m AGL: fixed / localizable | median error m | median estimate m | wrong fixes |");
    println!("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |");
    let num = |v: Option<f64>, decimals: usize| {
        v.map_or_else(|| "n/a".to_owned(), |x| format!("{x:.decimals$}"))
    };
    let fixed = |r: &ResultRow| r.error_m().is_some_and(|e| e < 50.0);
    let low = |s: &SimPhoto| s.true_altitude.0 < LOW_AGL_M;
    for class in CellClass::ALL {
        let picked: Vec<(&SimPhoto, ResultRow)> = sims
            .iter()
            .zip(rows)
            .filter(|(s, _)| layer.class_at(s.position) == class)
            .map(|(s, r)| (s, r.to_row()))
            .collect();
        if picked.is_empty() {
            continue;
        }
        let every: Vec<ResultRow> = picked.iter().map(|(_, r)| r.clone()).collect();
        let judged: Vec<&(&SimPhoto, ResultRow)> =
            picked.iter().filter(|(s, _)| s.localizable).collect();
        let localized = judged.iter().filter(|(_, r)| fixed(r)).count();
        let low_judged: Vec<_> = judged.iter().filter(|(s, _)| low(s)).collect();
        let low_localized = low_judged.iter().filter(|(_, r)| fixed(r)).count();
        let summary = Summary::from_rows(&every);
        let estimate = percentile(
            &sorted(
                every
                    .iter()
                    .filter_map(|r| r.fix())
                    .map(|f| f.error_estimate.0),
            ),
            50.0,
        );
        let rate = (!judged.is_empty()).then(|| 100.0 * localized as f64 / judged.len() as f64);
        println!(
            "| {class} | {} | {} | {localized} | {} | {low_localized} / {} | {} | {} | {} |",
            every.len(),
            judged.len(),
            num(rate, 0),
            low_judged.len(),
            num(summary.median_m, 2),
            num(estimate, 2),
            summary.wrong_fixes,
        );
    }
    // Point-biserial correlation (Pearson's r with a 0/1 variable) of the score with a fix
    // within 50 m, over the localizable photos in rated cells.
    let r = |keep: &dyn Fn(&SimPhoto) -> bool| {
        let pairs: Vec<(f64, f64)> = sims
            .iter()
            .zip(rows)
            .filter(|(s, _)| s.localizable && keep(s))
            .filter_map(|(s, r)| {
                let cell = layer
                    .at(s.position)
                    .filter(|c| c.class != CellClass::NoImagery)?;
                Some((
                    f64::from(cell.score),
                    f64::from(u8::from(fixed(&r.to_row()))),
                ))
            })
            .collect();
        let n = pairs.len() as f64;
        let (mx, my) = (
            pairs.iter().map(|p| p.0).sum::<f64>() / n,
            pairs.iter().map(|p| p.1).sum::<f64>() / n,
        );
        let cov: f64 = pairs.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
        let vx: f64 = pairs.iter().map(|p| (p.0 - mx).powi(2)).sum();
        let vy: f64 = pairs.iter().map(|p| (p.1 - my).powi(2)).sum();
        (cov / (vx * vy).sqrt(), pairs.len())
    };
    let ((all, n_all), (below, n_low)) = (r(&|_| true), r(&low));
    println!(
        "\nr(cell score, fixed < 50 m) = {all:.2} over {n_all} localizable photos in rated cells, {below:.2} over the {n_low} below {LOW_AGL_M} m (NaN: all fixed)"
    );
}

/// The map-scale benchmark: `sims` (rendered from the map) without a prior against maps
/// `args.scales` times its area, each built here (the map plus mirrored copies): cost per
/// photo by stage, recall, wrong fixes, how often the true place was in the retrieval
/// shortlist, and the costs extrapolated to 100 km² from the largest scale measured.
fn scale_table(
    args: &Args,
    preset: Preset,
    map: &Map,
    sims: &[SimPhoto],
    metas: &[PhotoMeta],
    dir: &Path,
) -> Result<(), Box<dyn std::error::Error>> {
    let tiles = map
        .tile_set()
        .ok_or_else(|| EngineError::Map("the map-scale benchmark needs a map.csv".into()))?;
    // Smallest first, so the last measured is the largest map.
    let mut scales = args.scales.clone();
    scales.sort_unstable();
    scales.dedup();
    if scales.first() == Some(&0) {
        return Err(
            EngineError::Invalid("--scales are multiples of the map's area, >= 1".into()).into(),
        );
    }
    let (nw, se) = tiles.bounds();
    let ground = |a: LatLon, b: LatLon| a.haversine(b).0;
    let corner = LatLon::new(nw.lat_deg(), se.lon_deg())?;
    let km2 = ground(nw, corner) * ground(corner, se) / 1e6;
    let extractor = engine::extractor(Default::default())?;
    println!("\n## {preset}: map scale, no prior (the map plus mirrored copies; km²: copies x the map's bounding box, {km2:.2} km²)");
    println!("| scale | km² | keypoints (finest) | windows | build s | cache MiB | search | fixed < 50 m | MAE m | wrong | true place shortlisted | p50 ms | p95 ms | retrieve p50 ms | match p50 ms |");
    println!("| ---: | ---: | ---: | ---: | ---: | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |");
    // (scale, km², p50 ms, retrieve p50 ms, cache MiB, build s) of the retrieval runs.
    let mut measured = Vec::new();
    // The largest index's window scoring: one query's time, and that for 100 km² of windows.
    let mut scoring = None;
    for &scale in &scales {
        let work =
            std::env::temp_dir().join(format!("wildfix-bench-x{scale}-{}", std::process::id()));
        let path = match scale {
            1 => args.map.clone(),
            n => wildfix_sim::mirror::write_mirrored_map(tiles, n, &work)?,
        };
        let t = Instant::now();
        let index = engine::build_index(
            &MapSpec::path(&path),
            extractor.as_ref(),
            IndexParams::default(),
            |_, _| {},
        )?;
        let build_s = t.elapsed().as_secs_f64();
        let cache = work.with_extension("wfx");
        index.save(&cache)?;
        let cache_mib = std::fs::metadata(&cache)?.len() as f64 / 1048576.0;
        if let Some(r) = &index.retrieval {
            let finest = &index.finest().features;
            let photo = finest.filter(|i, _| i < 1024);
            let query = r.codebook.describe(&photo);
            let repeats = (100.0 / (km2 * scale as f64)).ceil() as usize;
            let time = |n: usize| {
                let t = Instant::now();
                for _ in 0..n {
                    std::hint::black_box(r.levels[0].similarities(&query));
                }
                ms(t.elapsed())
            };
            time(1); // warm
            let one = p_ms((0..5).map(|_| time(1)), 50.0);
            // A whole shortlist of the same keypoints: the scoring plus the landmark look-ups.
            let shortlist = p_ms(
                (0..5).map(|_| {
                    let t = Instant::now();
                    std::hint::black_box(r.shortlist(0, finest, &photo, 4 * photo.len()));
                    ms(t.elapsed())
                }),
                50.0,
            );
            let landmarks = r.levels[0].landmarks();
            let grown = (landmarks as f64 * 100.0 / (km2 * scale as f64)) as usize;
            scoring = Some(Scoring {
                one,
                many: time(repeats),
                lookups: (shortlist - one).max(0.0),
                lookup_growth: lookup_work(grown) / lookup_work(landmarks),
            });
        }
        let windows: usize = index
            .retrieval
            .as_ref()
            .map_or(0, |r| r.levels.iter().map(|c| c.windows()).sum());
        let searches: &[(&str, f64)] = if args.scale_baseline {
            &[
                ("retrieval", args.shortlist_footprints),
                ("whole map", f64::INFINITY),
            ]
        } else {
            &[("retrieval", args.shortlist_footprints)]
        };
        let mut runs = Vec::new();
        for &(search, footprints) in searches {
            let localizer = engine::build(
                &EngineConfig {
                    shortlist_footprints: footprints,
                    ..EngineConfig::new(&cache)
                },
                |_, _| {},
            )?;
            let rows = batch::run(&localizer, metas, dir, BatchOptions::default(), |_| {});
            let judged: Vec<ResultRow> = sims
                .iter()
                .zip(&rows)
                .filter(|(s, _)| s.localizable)
                .map(|(_, r)| r.to_row())
                .collect();
            let summary = Summary::from_rows(&judged);
            let wrong = Summary::from_rows(&result_rows(&rows)).wrong_fixes;
            let shortlisted = sims
                .iter()
                .zip(&rows)
                .filter(|(s, r)| s.localizable && !r.outcome.shortlist.is_empty())
                .map(|(s, r)| r.outcome.shortlist.iter().any(|a| a.contains(s.position)))
                .collect::<Vec<_>>();
            let hit = shortlisted.iter().filter(|&&h| h).count();
            let stage = |f: fn(&StageTimes) -> Duration| {
                p_ms(rows.iter().map(|r| ms(f(&r.outcome.times))), 50.0)
            };
            let total = |p| p_ms(rows.iter().map(|r| ms(r.outcome.times.total)), p);
            println!(
                "| {scale}x | {:.1} | {} | {windows} | {build_s:.1} | {cache_mib:.1} | {search} | {}/{} | {} | {wrong} | {} | {:.0} | {:.0} | {:.1} | {:.1} |",
                km2 * scale as f64,
                index.finest().features.len(),
                summary.localized,
                summary.total,
                summary.mae_m.map_or_else(|| "n/a".into(), |m| format!("{m:.2}")),
                if shortlisted.is_empty() { "n/a".into() } else { format!("{hit}/{}", shortlisted.len()) },
                total(50.0),
                total(95.0),
                stage(|t| t.retrieve),
                stage(|t| t.matching),
            );
            if search == "retrieval" {
                measured.push((
                    scale,
                    km2 * scale as f64,
                    total(50.0),
                    stage(|t| t.retrieve),
                    cache_mib,
                    build_s,
                ));
            }
            runs.push(rows);
        }
        // What the shortlist cost: photos the whole-map search fixed and retrieval did not.
        if let [shortlisted, whole] = &runs[..] {
            let fixed = |r: &Localized| r.to_row().error_m().is_some_and(|e| e < 50.0);
            for ((sim, a), b) in sims.iter().zip(shortlisted).zip(whole) {
                if fixed(b) && !fixed(a) {
                    let seen = a
                        .outcome
                        .shortlist
                        .iter()
                        .position(|w| w.contains(sim.position));
                    println!(
                        "  {scale}x: {} lost by retrieval: {} (true place {})",
                        a.filename,
                        a.to_row()
                            .result
                            .err()
                            .unwrap_or_else(|| "a fix >= 50 m off".into()),
                        seen.map_or_else(
                            || "not shortlisted".into(),
                            |i| format!("in window {}", i + 1)
                        )
                    );
                }
            }
        }
        let _ = std::fs::remove_file(&cache);
        let _ = std::fs::remove_dir_all(&work);
    }
    // What grows with the area: the cache, the build, and in each shortlisted attempt the
    // windows scored (measured: the largest index's finest windows scored over and over, as
    // many as 100 km² has) and the landmark look-ups once the vocabulary is at its largest
    // (their measured time times the growth of their dot products). The match and a prior's
    // region (read by block) are bounded whatever the area.
    if let (Some(&(scale, area, p50, retrieve, mib, build)), Some(s)) =
        (measured.last(), scoring.as_ref())
    {
        let k = 100.0 / area;
        let more = s.many - s.one + s.lookups * (s.lookup_growth - 1.0);
        println!(
            "\nextrapolated from {scale}x to 100 km² (x{k:.1} the area): scoring the finest windows {:.2} -> {:.1} ms per shortlisted attempt (measured), landmark look-ups {:.1} ms x{:.1} (their dot products), so p50 {:.0} ms per photo for one attempt (retrieval {retrieve:.1} -> {:.1} ms), each further attempt {more:.1} ms more; cache {:.0} MiB, build-map {:.0} s",
            s.one,
            s.many,
            s.lookups,
            s.lookup_growth,
            p50 + more,
            retrieve + more,
            mib * k,
            build * k
        );
    }
    Ok(())
}

/// One shortlist's cost on the largest map measured, ms, and how it grows to 100 km².
struct Scoring {
    /// Scoring the finest level's windows once.
    one: f64,
    /// Scoring as many windows as 100 km² has.
    many: f64,
    /// The landmark look-ups of one shortlist (the whole shortlist less the scoring).
    lookups: f64,
    /// Their dot products at 100 km² over those measured.
    lookup_growth: f64,
}

/// WildNav's Algorithm 1 cost model: for each photo, extract every tile's features afresh,
/// match against each tile alone, keep the tile with the most inliers.
fn exhaustive(
    map: &Map,
    params: IndexParams,
    request: &PhotoRequest,
) -> Result<Outcome, EngineError> {
    let start = Instant::now();
    let mut best: Option<Outcome> = None;
    let tiles = map
        .tile_set()
        .ok_or_else(|| EngineError::Map("the exhaustive mode needs a map.csv".into()))?;
    for tile in &tiles.tiles {
        let one = Map {
            sources: vec![Source::Tiles(TileSet {
                dir: tiles.dir.clone(),
                tiles: vec![tile.clone()],
            })],
        };
        let extractor = engine::extractor(Default::default())?;
        let index = std::sync::Arc::new(MapIndex::build(
            &one,
            extractor.as_ref(),
            params.clone(),
            |_, _| {},
        )?);
        let method = DeepFeatures::new(
            extractor,
            Box::new(engine::search_matcher()),
            None,
            index.clone(),
            1024,
        )?;
        let outcome =
            Localizer::new(index, Box::new(method), LocalizerParams::default()).localize(request);
        let inliers = |o: &Outcome| o.result.as_ref().map_or(0, |f| f.inliers);
        if best.as_ref().is_none_or(|b| inliers(&outcome) > inliers(b)) {
            best = Some(outcome);
        }
    }
    let mut out = best.ok_or_else(|| EngineError::Map("no tiles".into()))?;
    out.times.total = start.elapsed();
    Ok(out)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args = Args::parse();
    wildfix_net::init_logging(args.log_format);
    wildfix_engine::onnx::init_runtime()?;
    let extractor = engine::extractor(Default::default())?;
    let t = Instant::now();
    let index = engine::build_index(
        &MapSpec::path(&args.map),
        extractor.as_ref(),
        IndexParams::default(),
        |_, _| {},
    )?;
    let build_s = t.elapsed().as_secs_f64();
    let cache = std::env::temp_dir().join(format!("wildfix-bench-{}.wfx", std::process::id()));
    index.save(&cache)?;
    let cache_mib = std::fs::metadata(&cache)
        .map(|m| m.len() as f64 / 1048576.0)
        .unwrap_or(0.0);
    let t = Instant::now();
    let localizer = engine::build(
        &EngineConfig {
            shortlist_footprints: args.shortlist_footprints,
            ..EngineConfig::new(&cache)
        },
        |_, _| {},
    )?;
    let load_ms = ms(t.elapsed());
    println!("# wildfix engine benchmark\n");
    println!(
        "map {} : {}, {} keypoints ({})",
        args.map.display(),
        index.map.sources[0].describe(),
        index.keypoints(),
        index
            .levels
            .iter()
            .map(|l| format!("{} at {} m/px", l.features.len(), l.gsd().0))
            .collect::<Vec<_>>()
            .join(", ")
    );
    println!("build-map {build_s:.2} s; cache {cache_mib:.1} MiB loads in {load_ms:.0} ms (ONNX session creation included)");
    // The rating again on its own, to time it (build-map did it once already).
    let layer = &index.localizability;
    let t = Instant::now();
    Localizability::rate(
        &index.levels,
        index.params.keypoints_per_mpx,
        &Coverage::of_layer(layer),
        &layer.params,
    )?;
    println!(
        "localizability: {layer}; rated in {:.0} ms",
        ms(t.elapsed())
    );

    let map = Map::from_csv(&args.map)?;
    for &preset in args.set.presets() {
        run_set(&args, preset, &map, &localizer, &cache, layer)?;
    }
    if let Some(mib) = peak_rss_mib() {
        println!("\npeak resident memory {mib:.0} MiB");
    }
    let _ = std::fs::remove_file(&cache);
    Ok(())
}

/// Simulates `preset`'s photos and prints every table for them: without and with a prior
/// (per condition too on the hard set), the other methods and the exhaustive mode.
fn run_set(
    args: &Args,
    preset: Preset,
    map: &Map,
    localizer: &Localizer,
    cache: &Path,
    layer: &Localizability,
) -> Result<(), Box<dyn std::error::Error>> {
    let dir = std::env::temp_dir().join(format!(
        "wildfix-bench-sim-{}-{}",
        preset.name(),
        std::process::id()
    ));
    std::fs::create_dir_all(&dir).map_err(|e| EngineError::io(&dir, e))?;
    let cfg = SimConfig {
        count: args.count,
        seed: args.seed,
        ..preset.config()
    };
    let sims = simulate(map, &cfg, &dir, |_| {})?;
    let metas = read_photo_metadata(&dir.join(METADATA_FILE))?;
    let localizable = sims.iter().filter(|s| s.localizable).count();
    println!("\n# {preset} set\n\nsimulated {} photos ({localizable} localizable) with heading bias {} deg, altitude error up to {:.0}%", sims.len(), cfg.heading_bias_deg, cfg.altitude_error_frac * 100.0);
    let conditions = preset == Preset::Hard;

    let global = batch::run(localizer, &metas, &dir, BatchOptions::default(), |_| {});
    stage_table(&format!("{preset}: no prior"), &global);
    if !args.scales.is_empty() {
        scale_table(args, preset, map, &sims, &metas, &dir)?;
    }
    if conditions {
        condition_table(&format!("{preset}: no prior"), &sims, &global);
    }
    localizability_table(&format!("{preset}: no prior"), layer, &sims, &global);

    // A tracker-like prior: centred 20 m off the truth with the given radius.
    let mut with_prior = Vec::new();
    for (meta, sim) in metas.iter().zip(&sims) {
        let centre = sim
            .position
            .moved_by(EastNorth {
                east: Metres(12.0),
                north: Metres(-16.0),
            })
            .expect("near the map");
        let one = std::slice::from_ref(meta);
        let options = BatchOptions {
            prior: Some(Prior {
                centre,
                radius: Metres(args.prior_radius_m),
            }),
            ..BatchOptions::default()
        };
        with_prior.extend(batch::run(localizer, one, &dir, options, |_| {}));
    }
    let title = format!("{preset}: prior of {} m", args.prior_radius_m);
    stage_table(&title, &with_prior);
    if conditions {
        condition_table(&title, &sims, &with_prior);
    }
    localizability_table(&title, layer, &sims, &with_prior);

    if args.methods > 0 {
        let first = &metas[..args.methods.min(metas.len())];
        for (title, config) in [
            (
                "xfeat+mnn, lighterglue on the refinement region",
                EngineConfig {
                    matcher: MatcherKind::Lightglue,
                    ..EngineConfig::new(cache)
                },
            ),
            (
                "template matching baseline",
                EngineConfig {
                    method: MethodKind::Template,
                    ..EngineConfig::new(cache)
                },
            ),
        ] {
            let other = engine::build(&config, |_, _| {})?;
            let rows = batch::run(&other, first, &dir, BatchOptions::default(), |_| {});
            stage_table(&format!("{preset}: {title}"), &rows);
        }
        stage_table(
            &format!("{preset}: default method, same photos"),
            &global[..first.len()],
        );
    }

    if args.exhaustive > 0 {
        let mut rows = Vec::new();
        // WildNav matched each tile at one resolution: the finest level only.
        let finest = levels_for(map.native_gsd()?)[..1].to_vec();
        for meta in metas.iter().take(args.exhaustive) {
            let bytes = std::fs::read(dir.join(&meta.filename))
                .map_err(|e| EngineError::io(&meta.filename, e))?;
            let outcome = exhaustive(
                map,
                IndexParams {
                    levels: finest.clone(),
                    ..IndexParams::default()
                },
                &PhotoRequest::from_meta(meta, bytes),
            )?;
            rows.push(Localized {
                filename: meta.filename.clone(),
                outcome,
                truth: meta.truth,
            });
        }
        let p50 = p_ms(rows.iter().map(|r| ms(r.outcome.times.total)), 50.0);
        let ours = p_ms(
            global
                .iter()
                .take(rows.len())
                .map(|r| ms(r.outcome.times.total)),
            50.0,
        );
        println!("\n## {preset}: WildNav exhaustive per-tile mode ({} photos)\np50 {p50:.0} ms per photo vs {ours:.0} ms with the prebuilt index: {:.1}x", rows.len(), p50 / ours);
        println!("\n{}", Summary::from_rows(&result_rows(&rows)));
    }
    if args.sift > 0 {
        sift_baseline(args, &dir, &metas, &global, preset.name())?;
    }
    if let Some((meta, _)) = metas.iter().zip(&sims).find(|(_, s)| s.localizable) {
        let bytes = std::fs::read(dir.join(&meta.filename))
            .map_err(|e| EngineError::io(&meta.filename, e))?;
        bounded_work(
            localizer,
            &PhotoRequest::from_meta(meta, bytes),
            preset.name(),
        )?;
    }
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}
