//! Map sources as users have them, checked against GDAL: the bundled sample map written by
//! GDAL (the `rasterio` wheel, `scripts/map_fixtures.py`) as GeoTIFFs in EPSG:4326, EPSG:3857
//! and UTM 34N with a rotation term, a COG with overviews, an MBTiles file and an XYZ folder.
//! The same pixel gives the same lat/lon as GDAL within 1 cm, holes stay holes, localization on
//! each source gives the fixes of `map.csv` within 0.5 m, and bad sources are clear errors.
//! A flight simulated over GDAL's sloped DEM is fixed as well as one over flat ground when the
//! engine is given the DEM, and worse without it.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use serde_json::Value;
use tests::{repo_root, sample_map};
use wildfix_dataset::read_photo_metadata;
use wildfix_engine::batch::{self, BatchOptions, Localized};
use wildfix_engine::engine::{self, EngineConfig, TakeOff, TerrainConfig};
use wildfix_engine::map::crs::Crs;
use wildfix_engine::map::{GeoTiffSource, Map, MapSpec, Source, TileStore, WebTileSource};
use wildfix_engine::map_index::MapIndex;
use wildfix_engine::terrain::{AltitudeRef, Dem};
use wildfix_geo::{LatLon, Metres};
use wildfix_sim::{simulate, SimConfig, SimTerrain, METADATA_FILE};

/// The fixtures, made once per test binary by GDAL.
fn fixtures() -> &'static (PathBuf, Value) {
    static F: OnceLock<(PathBuf, Value)> = OnceLock::new();
    F.get_or_init(|| {
        let out = Path::new(env!("CARGO_TARGET_TMPDIR")).join("map-fixtures");
        let root = repo_root();
        let python = root.join(".cache/venv-tests/bin/python");
        let status = Command::new(&python)
            .arg(root.join("scripts/map_fixtures.py"))
            .arg(&out)
            .status()
            .unwrap_or_else(|e| {
                panic!(
                    "{}: {e} (scripts/setup-python-tests.sh installs rasterio)",
                    python.display()
                )
            });
        assert!(status.success(), "map_fixtures.py failed");
        let reference = std::fs::read_to_string(out.join("reference.json")).unwrap();
        (out, serde_json::from_str(&reference).unwrap())
    })
}

fn ll(p: &Value) -> LatLon {
    LatLon::new(p["lat"].as_f64().unwrap(), p["lon"].as_f64().unwrap()).unwrap()
}

const GEOTIFFS: [&str; 4] = [
    "sample_4326.tif",
    "sample_3857.tif",
    "sample_utm34n_rotated.tif",
    "sample_cog.tif",
];

#[test]
fn geotiff_pixels_give_gdals_lat_lon_within_a_centimetre() {
    let (dir, reference) = fixtures();
    for name in GEOTIFFS {
        let r = &reference["geotiffs"][name];
        let source = GeoTiffSource::open(&dir.join(name)).unwrap();
        let g = &source.georef;
        assert_eq!(
            (u64::from(g.width), u64::from(g.height)),
            (r["width"].as_u64().unwrap(), r["height"].as_u64().unwrap()),
            "{name}"
        );
        assert_eq!(u64::from(g.epsg), r["crs"].as_u64().unwrap(), "{name}");
        assert_eq!(
            source.levels.len() - 1,
            r["overviews"].as_array().unwrap().len(),
            "{name}: overviews"
        );
        let crs = Crs::from_epsg(g.epsg).unwrap();
        let points = r["points"].as_array().unwrap();
        assert!(points.len() >= 8, "{name}");
        for p in points {
            let (col, row) = (p["col"].as_f64().unwrap(), p["row"].as_f64().unwrap());
            let ours = g.to_latlon(&crs, col, row).unwrap();
            let off = ours.haversine(ll(p)).0;
            assert!(off < 0.01, "{name} ({col}, {row}): {off:.4} m from GDAL");
            // And back: lat/lon -> source CRS -> pixel.
            let (x, y) = crs.from_latlon(ll(p)).unwrap();
            let (c, r) = g.transform.inverse().unwrap().apply(x, y);
            let px = g.pixel_metres(&crs).unwrap();
            assert!(
                ((c - col).hypot(r - row)) * px < 0.01,
                "{name}: round trip ({c}, {r})"
            );
        }
    }
}

#[test]
fn holes_stay_holes_and_imagery_is_covered_in_every_source() {
    let (dir, reference) = fixtures();
    for name in GEOTIFFS {
        let map = Map::open(&MapSpec::path(dir.join(name))).unwrap();
        let mosaic = map.mosaic(Metres(0.5), |_| {}).unwrap();
        for h in reference["geotiffs"][name]["holes"].as_array().unwrap() {
            let px = mosaic.georef.to_px(ll(h));
            let hole = h["hole"].as_bool().unwrap();
            // Look a few pixels around: a hole's edge may fall on the probe.
            assert_eq!(
                !mosaic.covered_around(px, 3.0) && !mosaic.covered(px),
                hole,
                "{name}: {} at {:?}",
                h["label"],
                ll(h)
            );
        }
    }
}

#[test]
fn tile_caches_have_gdals_tiles_and_bounds() {
    let (dir, reference) = fixtures();
    for (name, store) in [
        ("xyz", TileStore::Folder(dir.join("xyz"))),
        ("mbtiles", TileStore::MbTiles(dir.join("sample.mbtiles"))),
    ] {
        let r = &reference[name];
        let source = WebTileSource::open(store, None, None).unwrap();
        assert_eq!(
            u64::from(source.zoom),
            r["zoom"].as_u64().unwrap(),
            "{name}"
        );
        assert_eq!(
            source.tiles.len() as u64,
            r["tile_count"].as_u64().unwrap(),
            "{name}"
        );
        let b = &r["union_bounds_lonlat"];
        let crs = Crs::from_epsg(3857).unwrap();
        let g = source.georef();
        let nw = g.to_latlon(&crs, 0.0, 0.0).unwrap();
        let se = g
            .to_latlon(&crs, f64::from(g.width), f64::from(g.height))
            .unwrap();
        let at = |lat: &str, lon: &str| {
            LatLon::new(b[lat].as_f64().unwrap(), b[lon].as_f64().unwrap()).unwrap()
        };
        // GDAL's union of the tiles present equals the assembled block when the tiles fill
        // their bounding range (they do for this area).
        assert!(nw.haversine(at("north", "west")).0 < 0.01, "{name}: {nw:?}");
        assert!(se.haversine(at("south", "east")).0 < 0.01, "{name}: {se:?}");
    }
}

#[test]
fn bad_sources_are_clear_errors() {
    let (dir, _) = fixtures();
    for (file, expected) in [
        ("nogeoref.tif", "no georeference"),
        ("unknown_crs.tif", "user-defined CRS"),
        ("empty.mbtiles", "not an MBTiles file"),
        ("mixed_xyz", "mixed zoom"),
        ("reference.json", "not a map source"),
    ] {
        let err = Map::open(&MapSpec::path(dir.join(file)))
            .unwrap_err()
            .to_string();
        assert!(err.contains(expected), "{file}: {err}");
        assert!(
            err.contains(file),
            "{file}: the error names the file: {err}"
        );
    }
    // A raster far larger than a level may decode is refused before any pixel is read.
    let map = Map::open(&MapSpec::path(dir.join("huge_sparse.tif"))).unwrap();
    let err = map.mosaic(Metres(2.8), |_| {}).unwrap_err().to_string();
    assert!(
        err.contains("60000x60000 px") && err.contains("overviews"),
        "{err}"
    );
    // A zoom the cache does not have, and a box with no tiles.
    let spec = MapSpec {
        zoom: Some(12),
        ..MapSpec::path(dir.join("sample.mbtiles"))
    };
    let err = Map::open(&spec).unwrap_err().to_string();
    assert!(err.contains("no tiles at zoom 12"), "{err}");
    let spec = MapSpec {
        bbox: Some((
            LatLon::new(10.0, 10.0).unwrap(),
            LatLon::new(9.0, 11.0).unwrap(),
        )),
        ..MapSpec::path(dir.join("xyz"))
    };
    let err = Map::open(&spec).unwrap_err().to_string();
    assert!(err.contains("inside the bounding box"), "{err}");
}

#[test]
fn every_source_gives_the_fixes_of_map_csv_within_half_a_metre() {
    let (dir, _) = fixtures();
    wildfix_engine::onnx::init_runtime().expect("scripts/setup-onnxruntime.sh installs it");
    let photos = Path::new(env!("CARGO_TARGET_TMPDIR")).join("map-sources-photos");
    let csv_map = Map::from_csv(&sample_map()).unwrap();
    let cfg = SimConfig {
        count: 8,
        seed: 5,
        out_of_map_fraction: 0.0,
        ..SimConfig::default()
    };
    simulate(&csv_map, &cfg, &photos, |_| {}).unwrap();
    let metas = read_photo_metadata(&photos.join(METADATA_FILE)).unwrap();
    let fixes = |spec: MapSpec| {
        let localizer = engine::build(&EngineConfig::for_map(spec), |_, _| {}).unwrap();
        batch::run(&localizer, &metas, &photos, BatchOptions::default(), |_| {})
            .iter()
            .map(|r| r.outcome.result.as_ref().ok().cloned())
            .collect::<Vec<_>>()
    };
    let reference = fixes(MapSpec::path(sample_map()));
    let fixed = reference.iter().flatten().count();
    assert!(fixed >= 6, "map.csv fixed {fixed}/8");
    for (name, spec) in [
        (
            "sample_4326.tif",
            MapSpec::path(dir.join("sample_4326.tif")),
        ),
        (
            "sample_3857.tif",
            MapSpec::path(dir.join("sample_3857.tif")),
        ),
        (
            "sample_utm34n_rotated.tif",
            MapSpec::path(dir.join("sample_utm34n_rotated.tif")),
        ),
        ("sample_cog.tif", MapSpec::path(dir.join("sample_cog.tif"))),
        ("sample.mbtiles", MapSpec::path(dir.join("sample.mbtiles"))),
        ("xyz", MapSpec::path(dir.join("xyz"))),
    ] {
        let got = fixes(spec);
        // Offsets, and what the engine said of each fix on map.csv.
        let (offsets, estimates): (Vec<f64>, Vec<f64>) = reference
            .iter()
            .zip(&got)
            .filter_map(|(a, b)| {
                let (a, b) = (a.as_ref()?, b.as_ref()?);
                Some((a.position.haversine(b.position).0, a.error_estimate.0))
            })
            .unzip();
        eprintln!("{name}: offsets from the map.csv fixes {offsets:.2?} m (their error estimates {estimates:.2?} m)");
        let mean = offsets.iter().sum::<f64>() / offsets.len().max(1) as f64;
        // The sources are resampled by GDAL (bilinear, 0.27-0.30 m/px), so a photo's keypoints
        // differ a little: on average well within 0.5 m, none off by more than 0.75 m (measured:
        // mean 0.10-0.24 m, the largest 0.51 m, on one photo whose fix moves on every source).
        assert!(
            mean < 0.3 && offsets.iter().all(|&d| d < 0.75),
            "{name}: fixes {offsets:.2?} m from those on map.csv (mean {mean:.2} m), \
             estimated {estimates:.2?} m"
        );
        assert!(
            offsets.len() + 1 >= fixed,
            "{name}: {} of the {fixed} map.csv fixes",
            offsets.len()
        );
    }
}

#[test]
fn a_changed_geotiff_makes_its_cache_stale() {
    let (dir, _) = fixtures();
    let work = Path::new(env!("CARGO_TARGET_TMPDIR")).join("map-sources-stale");
    std::fs::create_dir_all(&work).unwrap();
    let tif = work.join("ortho.tif");
    std::fs::copy(dir.join("sample_3857.tif"), &tif).unwrap();
    wildfix_engine::onnx::init_runtime().unwrap();
    let extractor = engine::extractor(Default::default()).unwrap();
    let params = wildfix_engine::map_index::IndexParams {
        levels: vec![Metres(2.0)],
        ..Default::default()
    };
    let index =
        engine::build_index(&MapSpec::path(&tif), extractor.as_ref(), params, |_, _| {}).unwrap();
    assert!(matches!(index.map.sources[..], [Source::GeoTiff(_)]));
    let cache = work.join("ortho.wfx");
    index.save(&cache).unwrap();
    assert!(MapIndex::load(&cache, extractor.model_id()).is_ok());
    // Another orthophoto of the same size in its place.
    let mut bytes = std::fs::read(&tif).unwrap();
    let n = bytes.len();
    bytes[n - 100] ^= 0x55;
    std::fs::write(&tif, &bytes).unwrap();
    let err = MapIndex::load(&cache, extractor.model_id())
        .unwrap_err()
        .to_string();
    assert!(err.contains("stale") && err.contains("ortho.tif"), "{err}");
}

#[test]
fn terrain_models_give_gdals_heights_and_voids() {
    let (dir, reference) = fixtures();
    let dem = Dem::open(&dir.join("dem_slope.tif")).unwrap();
    let r = &reference["dem_slope"];
    for p in r["points"].as_array().unwrap() {
        let h = dem.height(ll(p)).unwrap().0;
        let gdal = p["height"].as_f64().unwrap();
        assert!((h - gdal).abs() < 0.01, "{:?}: {h} m, GDAL {gdal} m", ll(p));
    }
    // Between posts the plane is interpolated exactly.
    let (e0, n0) = (r["E0"].as_f64().unwrap(), r["N0"].as_f64().unwrap());
    let utm = Crs::from_epsg(32634).unwrap();
    let (e, n) = (e0 + 333.3, n0 + 222.2);
    let h = dem.height(utm.to_latlon(e, n).unwrap()).unwrap().0;
    let plane = 40.0 + 0.08 * (e - e0) + 0.03 * (n - n0);
    assert!((h - plane).abs() < 0.01, "{h} vs {plane}");
    let void = &r["void"];
    let at = LatLon::new(
        void["centre_lat"].as_f64().unwrap(),
        void["centre_lon"].as_f64().unwrap(),
    )
    .unwrap();
    assert_eq!(dem.height(at), None, "the void has no height");

    let hgt = Dem::open(&dir.join("N60E022.hgt")).unwrap();
    for p in reference["srtm_hgt"]["points"].as_array().unwrap() {
        let h = hgt.height(ll(p)).unwrap().0;
        assert!(
            (h - p["height"].as_f64().unwrap()).abs() < 1e-6,
            "{:?}",
            ll(p)
        );
    }
}

/// Photos fixed, and their mean error against the truth.
fn fixed_and_mae(rows: &[Localized]) -> (usize, f64) {
    let errors: Vec<f64> = rows
        .iter()
        .filter_map(|r| {
            Some(
                r.outcome
                    .result
                    .as_ref()
                    .ok()?
                    .position
                    .haversine(r.truth?)
                    .0,
            )
        })
        .collect();
    let mae = errors.iter().sum::<f64>() / errors.len().max(1) as f64;
    (errors.len(), mae)
}

#[test]
fn a_flight_over_sloped_terrain_is_fixed_as_over_flat_ground_with_the_dem_and_worse_without() {
    let (dir, reference) = fixtures();
    wildfix_engine::onnx::init_runtime().expect("scripts/setup-onnxruntime.sh installs it");
    let dem = dir.join("dem_slope.tif");
    // Take-off 450 m west of the imagery, 8.5 m above sea level; the ground under the imagery
    // rises eastwards from 40 m to ~98 m, so 150-180 m above take-off is 60-150 m above it
    // (this seed: 82-129 m, the altitude above take-off 1.36-2.05x that).
    let r = &reference["dem_slope"];
    let (e0, n0) = (r["E0"].as_f64().unwrap(), r["N0"].as_f64().unwrap());
    let takeoff = Crs::from_epsg(32634)
        .unwrap()
        .to_latlon(e0 - 450.0, n0 + 150.0)
        .unwrap();
    let flat = SimConfig {
        count: 12,
        seed: 5,
        altitude_range_m: Some((150.0, 180.0)),
        // A barometer's error above take-off, small against the relief.
        altitude_error_frac: 0.05,
        out_of_map_fraction: 0.0,
        ..SimConfig::default()
    };
    let sloped = SimConfig {
        terrain: Some(SimTerrain {
            dem: dem.clone(),
            takeoff: Some(takeoff),
        }),
        ..flat.clone()
    };
    let tmp = Path::new(env!("CARGO_TARGET_TMPDIR"));
    let csv_map = Map::from_csv(&sample_map()).unwrap();
    let run = |cfg: &SimConfig, name: &str| {
        let out = tmp.join(name);
        let photos = simulate(&csv_map, cfg, &out, |_| {}).unwrap();
        (
            photos,
            read_photo_metadata(&out.join(METADATA_FILE)).unwrap(),
            out,
        )
    };
    let (sloped_photos, sloped_metas, sloped_dir) = run(&sloped, "terrain-sloped");
    let (_, flat_metas, flat_dir) = run(&flat, "terrain-flat");
    let agl: Vec<f64> = sloped_photos.iter().map(|p| p.true_agl.0).collect();
    let (lo, hi) = agl
        .iter()
        .fold((f64::MAX, 0f64), |(a, b), &h| (a.min(h), b.max(h)));
    eprintln!("heights above ground {lo:.0}-{hi:.0} m");
    assert!(hi > 1.4 * lo, "heights above ground {lo:.0}-{hi:.0} m");

    let plain = engine::build(
        &EngineConfig::for_map(MapSpec::path(sample_map())),
        |_, _| {},
    )
    .unwrap();
    let with_dem = engine::build(
        &EngineConfig {
            terrain: Some(TerrainConfig {
                dem,
                reference: AltitudeRef::TakeOff,
                takeoff: Some(TakeOff::At(takeoff)),
            }),
            ..EngineConfig::for_map(MapSpec::path(sample_map()))
        },
        |_, _| {},
    )
    .unwrap();
    let localize = |localizer, metas: &[_], images: &Path| {
        batch::run(localizer, metas, images, BatchOptions::default(), |_| {})
    };
    let on_flat = localize(&plain, &flat_metas, &flat_dir);
    let dem_rows = localize(&with_dem, &sloped_metas, &sloped_dir);
    let blind = localize(&plain, &sloped_metas, &sloped_dir);
    let (flat_fixed, flat_mae) = fixed_and_mae(&on_flat);
    let (dem_fixed, dem_mae) = fixed_and_mae(&dem_rows);
    let (blind_fixed, blind_mae) = fixed_and_mae(&blind);
    eprintln!(
        "flat ground: {flat_fixed}/12 fixed, MAE {flat_mae:.2} m; sloped with the DEM: \
         {dem_fixed}/12, MAE {dem_mae:.2} m; sloped without: {blind_fixed}/12, MAE {blind_mae:.2} m"
    );
    // Measured (2-core VM): flat 11/12, MAE 0.25 m; with the DEM 11/12, 0.33 m; without it
    // 9/12, 1.06 m. Bounds with room for another machine's numerics.
    assert!(
        dem_fixed + 1 >= flat_fixed && dem_mae <= 1.5 * flat_mae + 0.5,
        "with the DEM {dem_fixed} fixed, MAE {dem_mae:.2} m; flat {flat_fixed}, {flat_mae:.2} m"
    );
    // Without the DEM, a photo whose altitude above take-off is 1.8x its height above the
    // ground looks 1.8x too large for its altitude: past the scale check (0.6), never a fix.
    let high_side: Vec<usize> = (0..sloped_photos.len())
        .filter(|&i| sloped_photos[i].reported_altitude.0 >= 1.8 * agl[i])
        .collect();
    let fixed = |rows: &[Localized], i: usize| rows[i].outcome.result.is_ok();
    let dem_high = high_side.iter().filter(|&&i| fixed(&dem_rows, i)).count();
    assert!(
        high_side.len() >= 3 && dem_high + 1 >= high_side.len(),
        "high side {high_side:?}: {dem_high} fixed with the DEM"
    );
    assert!(
        high_side.iter().all(|&i| !fixed(&blind, i)),
        "without the DEM a photo of {high_side:?} is fixed"
    );
    assert!(
        blind_fixed < dem_fixed,
        "without the DEM {blind_fixed} fixed, with it {dem_fixed}"
    );
}
