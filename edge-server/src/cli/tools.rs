//! Map and evaluation tools: `build-map` (the map-feature cache), `localize` (a WildNav
//! dataset to results.csv), `simulate` (photos with truth rendered from a map) and `demo` (an
//! edge and a drone on loopback).

use std::path::{Path, PathBuf};
use std::time::Duration;

use clap::Args;

use wildfix_agent::replay::Pacing;
use wildfix_dataset::{
    read_photo_metadata, write_results_csv, write_track, PathPolicy, ResultRow, Summary,
    TrackFormat,
};
use wildfix_edge::demo::{self, DemoOptions};
use wildfix_edge::ServiceError;
use wildfix_engine::batch::{self, BatchOptions};
use wildfix_engine::engine::{
    self, EngineConfig, ExtractorKind, MatcherKind, MethodKind, TakeOff, TerrainConfig,
};
use wildfix_engine::localizability;
use wildfix_engine::map::{Map, MapSpec};
use wildfix_engine::map_index::IndexParams;
use wildfix_engine::terrain::AltitudeRef;
use wildfix_engine::EngineError;
use wildfix_geo::{LatLon, Metres, Prior};
use wildfix_sim::{simulate, Preset, SimConfig};

use super::choice::choice;
use super::progress;

/// How the map is indexed (`build-map`, `localize`).
#[derive(Args)]
pub struct IndexArgs {
    /// Ground resolutions of the map's pyramid levels, metres per pixel, finest first
    /// (comma-separated, each at least 1.2x the one before); a photo is matched at the level
    /// nearest its own resolution. Default: from the imagery's resolution, 0.175 x 2^k m/px
    /// from the first at or above it up to 2.8 (0.175 to 2.8 for the WildNav tiles' 0.135
    /// m/px, 0.35 to 2.8 for 0.27-0.35 m/px imagery).
    #[arg(long, value_delimiter = ',', conflicts_with = "gsd")]
    levels: Vec<f64>,
    /// Finest level's resolution, metres per pixel; the coarser levels follow at 2x and 4x
    /// it (the short form of `--levels G,2G,4G`).
    #[arg(long)]
    gsd: Option<f64>,
}

impl IndexArgs {
    fn params(&self) -> Result<IndexParams, EngineError> {
        let levels = match self.gsd {
            Some(g) => vec![Metres(g), Metres(2.0 * g), Metres(4.0 * g)],
            None => self.levels.iter().map(|&g| Metres(g)).collect(),
        };
        let params = IndexParams {
            levels,
            ..IndexParams::default()
        };
        params.validate()?;
        Ok(params)
    }
}

/// The map's sources (`build-map`, `localize`).
#[derive(Args)]
pub struct MapArgs {
    /// A map source: WildNav `map.csv`, a GeoTIFF/COG (`.tif`; EPSG:4326, 3857, UTM...), an
    /// MBTiles file or an XYZ tile folder (`{z}/{x}/{y}.png|jpg`); repeat for several (later
    /// ones on top). `localize` also takes a cache from `build-map`.
    #[arg(long, required = true)]
    map: Vec<PathBuf>,
    /// Zoom level of the tile caches (default: the only one an XYZ folder has, the deepest of
    /// an MBTiles).
    #[arg(long, value_parser = clap::value_parser!(u8).range(0..=24))]
    zoom: Option<u8>,
    /// Area of the tile caches to use: WEST,SOUTH,EAST,NORTH in degrees (default: all tiles).
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
    bbox: Option<Vec<f64>>,
}

impl MapArgs {
    pub(super) fn spec(&self) -> Result<MapSpec, EngineError> {
        let bbox = match self.bbox.as_deref() {
            None => None,
            Some(&[w, s, e, n]) if w < e && s < n => {
                let at = |lat, lon| {
                    LatLon::new(lat, lon).map_err(|e| EngineError::Invalid(format!("--bbox: {e}")))
                };
                Some((at(n, w)?, at(s, e)?))
            }
            Some(_) => {
                return Err(EngineError::Invalid(
                    "--bbox is WEST,SOUTH,EAST,NORTH with west < east and south < north".into(),
                ))
            }
        };
        Ok(MapSpec {
            paths: self.map.clone(),
            zoom: self.zoom,
            bbox,
        })
    }
}

/// `build-map`.
#[derive(Args)]
pub struct BuildMapArgs {
    #[command(flatten)]
    map: MapArgs,
    /// Cache file to write; the localizability layer is written beside it, with the same
    /// stem: `<stem>.localizability.tif` (a GeoTIFF of each cell's score) and
    /// `<stem>.low-confidence.geojson` (the poor cells).
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    index: IndexArgs,
    /// Extractor the cache is for.
    #[arg(long, value_parser = choice::<ExtractorKind>(), default_value_t)]
    extractor: ExtractorKind,
}

impl BuildMapArgs {
    /// Extracts the map's features and writes the cache and the localizability layer.
    pub fn run(self) -> Result<(), ServiceError> {
        let extractor = engine::extractor(self.extractor)?;
        let pb = progress::map_features();
        let index = engine::build_index(
            &self.map.spec()?,
            extractor.as_ref(),
            self.index.params()?,
            progress::follow(&pb),
        )?;
        pb.finish();
        index.save(&self.out)?;
        let levels: Vec<String> = index
            .levels
            .iter()
            .map(|l| format!("{} at {} m/px", l.features.len(), l.gsd().0))
            .collect();
        let sources: Vec<String> = index.map.sources.iter().map(|s| s.describe()).collect();
        println!(
            "wrote {} ({} keypoints: {}; from {})",
            self.out.display(),
            index.keypoints(),
            levels.join(", "),
            sources.join(", ")
        );
        let layer = &index.localizability;
        let (tif, geojson) = (
            self.out.with_extension("localizability.tif"),
            self.out.with_extension("low-confidence.geojson"),
        );
        localizability::files::save(layer, &tif, &geojson)?;
        println!("localizability: {layer}");
        if let Some(e) = layer.grid.extent() {
            println!(
                "localizability grid: west {:.10} south {:.10} east {:.10} north {:.10}",
                e.west, e.south, e.east, e.north
            );
        }
        println!("wrote {} and {}", tif.display(), geojson.display());
        Ok(())
    }
}

/// `localize`.
#[derive(Args)]
pub struct LocalizeArgs {
    #[command(flatten)]
    map: MapArgs,
    /// WildNav `photo_metadata.csv`.
    #[arg(long)]
    photos: PathBuf,
    /// Folder of the images (default: the folder of the metadata file).
    #[arg(long)]
    images: Option<PathBuf>,
    /// results.csv to write.
    #[arg(long)]
    out: PathBuf,
    /// Read the metadata's files even when they are absolute, have `..` or lead out of the
    /// images folder (by default such rows are refused).
    #[arg(long)]
    allow_outside_paths: bool,
    /// Write the thesis' plots (track, error per photo, error box plot) into this folder.
    #[arg(long)]
    plot: Option<PathBuf>,
    /// Also write every photo as a GeoJSON FeatureCollection (fixes as points, the track as
    /// a line; for QGIS).
    #[arg(long)]
    geojson: Option<PathBuf>,
    /// Also write the fixes as a KML track (for Google Earth).
    #[arg(long)]
    kml: Option<PathBuf>,
    /// Also write the fixes as a GPX track.
    #[arg(long)]
    gpx: Option<PathBuf>,
    /// Time budget per photo, milliseconds: the search ends there and answers with what it
    /// found, or a "deadline" no-fix. Default: no limit.
    #[arg(long)]
    deadline_ms: Option<u64>,
    /// Camera horizontal field of view for every photo, overriding EXIF and metadata.
    #[arg(long)]
    hfov_deg: Option<f64>,
    /// Prior latitude for every photo.
    #[arg(long, requires_all = ["prior_lon", "prior_radius_m"])]
    prior_lat: Option<f64>,
    /// Prior longitude.
    #[arg(long)]
    prior_lon: Option<f64>,
    /// Prior radius in metres.
    #[arg(long)]
    prior_radius_m: Option<f64>,
    /// Use the previous fix as the prior of the next photo.
    #[arg(long)]
    track: bool,
    /// Registration method.
    #[arg(long, value_parser = choice::<MethodKind>(), default_value_t)]
    method: MethodKind,
    /// Keypoint extractor of the deep method.
    #[arg(long, value_parser = choice::<ExtractorKind>(), default_value_t)]
    extractor: ExtractorKind,
    /// Descriptor matcher of the deep method.
    #[arg(long, value_parser = choice::<MatcherKind>(), default_value_t)]
    matcher: MatcherKind,
    #[command(flatten)]
    index: IndexArgs,
    #[command(flatten)]
    terrain: TerrainArgs,
}

/// The ground under the photos (`localize`, `serve`).
#[derive(Args)]
pub struct TerrainArgs {
    /// Terrain model: an SRTM `.hgt` tile or a GeoTIFF DEM (heights above mean sea level);
    /// the photos' scale then uses their height above the ground under them.
    #[arg(long, requires = "altitude_ref")]
    dem: Option<PathBuf>,
    /// What the photos' altitudes are measured from: `ground` (no terrain model needed),
    /// `takeoff` (DJI RelativeAltitude; give --takeoff or --takeoff-msl-m) or `msl`.
    #[arg(long, value_parser = ["ground", "takeoff", "msl"])]
    altitude_ref: Option<String>,
    /// Take-off point height above mean sea level, metres.
    #[arg(long, conflicts_with = "takeoff")]
    takeoff_msl_m: Option<f64>,
    /// Take-off point LAT,LON (its height is read from the terrain model).
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
    takeoff: Option<Vec<f64>>,
}

impl TerrainArgs {
    /// The terrain settings, `None` when altitudes are above the ground (the default).
    pub(super) fn config(&self) -> Result<Option<TerrainConfig>, EngineError> {
        let reference: AltitudeRef = self.altitude_ref.as_deref().unwrap_or("ground").parse()?;
        let Some(dem) = &self.dem else {
            if reference != AltitudeRef::Ground {
                return Err(EngineError::Invalid(
                    "--altitude-ref takeoff|msl needs a terrain model (--dem)".into(),
                ));
            }
            return Ok(None);
        };
        let takeoff = match (self.takeoff_msl_m, self.takeoff.as_deref()) {
            (Some(h), _) => Some(TakeOff::Msl(Metres(h))),
            (None, Some(&[lat, lon])) => {
                Some(TakeOff::At(LatLon::new(lat, lon).map_err(|e| {
                    EngineError::Invalid(format!("--takeoff: {e}"))
                })?))
            }
            (None, Some(_)) => {
                return Err(EngineError::Invalid("--takeoff is LAT,LON".into()));
            }
            (None, None) => None,
        };
        Ok(Some(TerrainConfig {
            dem: dem.clone(),
            reference,
            takeoff,
        }))
    }
}

impl LocalizeArgs {
    /// Localizes every photo, printing each answer, then writes results.csv, prints the
    /// summary and writes the plots if asked.
    pub fn run(self) -> Result<(), ServiceError> {
        let prior = match (self.prior_lat, self.prior_lon, self.prior_radius_m) {
            (Some(lat), Some(lon), Some(r)) => Some(Prior {
                centre: LatLon::new(lat, lon).map_err(|e| EngineError::Invalid(e.to_string()))?,
                radius: Metres(r),
            }),
            _ => None,
        };
        let config = EngineConfig {
            method: self.method,
            extractor: self.extractor,
            matcher: self.matcher,
            index: self.index.params()?,
            terrain: self.terrain.config()?,
            ..EngineConfig::for_map(self.map.spec()?)
        };
        let localizer = progress::localizer(&config)?;
        let photos = read_photo_metadata(&self.photos)?;
        let images = self.images.clone().unwrap_or_else(|| {
            self.photos
                .parent()
                .map(Path::to_path_buf)
                .unwrap_or_default()
        });
        let options = BatchOptions {
            hfov_deg: self.hfov_deg,
            prior,
            track: self.track,
            paths: if self.allow_outside_paths {
                PathPolicy::Anywhere
            } else {
                PathPolicy::Confined
            },
            deadline: self.deadline_ms.map(Duration::from_millis),
        };
        println!(
            "method: {}, {} photos",
            localizer.method_name(),
            photos.len()
        );
        let rows = batch::run(&localizer, &photos, &images, options, print_answer);
        let rows: Vec<ResultRow> = rows.iter().map(batch::Localized::to_row).collect();
        write_results_csv(&self.out, &rows)?;
        let name = self.photos.display().to_string();
        for (path, format) in [
            (&self.geojson, TrackFormat::GeoJson),
            (&self.kml, TrackFormat::Kml),
            (&self.gpx, TrackFormat::Gpx),
        ] {
            if let Some(path) = path {
                write_track(path, format, &name, &rows)?;
                println!("wrote {}", path.display());
            }
        }
        println!("{}", Summary::from_rows(&rows));
        if let Some(dir) = &self.plot {
            for p in wildfix_eval::write_plots(dir, &rows)? {
                println!("wrote {}", p.display());
            }
        }
        Ok(())
    }
}

/// One photo's line: its fix (and error, where the truth is known) or why there is none.
fn print_answer(row: &batch::Localized) {
    let what = match (&row.outcome.result, row.to_row().error_m()) {
        (Ok(fix), Some(err)) => format!(
            "fix {:.7},{:.7} error {err:.1} m (est. {:.1} m)",
            fix.position.lat_deg(),
            fix.position.lon_deg(),
            fix.error_estimate.0
        ),
        (Ok(fix), None) => format!(
            "fix {:.7},{:.7} (est. {:.1} m)",
            fix.position.lat_deg(),
            fix.position.lon_deg(),
            fix.error_estimate.0
        ),
        (Err(reason), _) => format!("no fix: {reason}"),
    };
    println!(
        "{:<24} {what} [{:.0} ms]",
        row.filename,
        row.outcome.times.total.as_secs_f64() * 1e3
    );
}

/// `simulate`: renders drone photos of a map with their metadata and truth (the easy set by
/// default; `--preset hard` for the hard conditions, `--config` for any other).
#[derive(Args)]
pub struct SimulateArgs {
    /// WildNav `map.csv`.
    #[arg(long)]
    map: PathBuf,
    /// Output folder (photos + photo_metadata.csv).
    #[arg(long)]
    out: PathBuf,
    /// Set to simulate.
    #[arg(long, value_parser = choice::<Preset>(), default_value_t)]
    preset: Preset,
    /// JSON (or JSON5) simulator configuration (wildfix-sim's SimConfig; fields left out keep the
    /// easy set's values) instead of a preset. --count and --seed still apply.
    #[arg(long, conflicts_with = "preset")]
    config: Option<PathBuf>,
    /// Number of photos.
    #[arg(long, default_value_t = 50)]
    count: usize,
    /// Random seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// A continuous flight instead of independent positions.
    #[arg(long)]
    track: bool,
    /// Share of photos placed over holes or outside the map.
    #[arg(long)]
    out_of_map_fraction: Option<f64>,
    /// Systematic compass error written into the metadata, degrees.
    #[arg(long)]
    heading_bias_deg: Option<f64>,
}

impl SimulateArgs {
    /// Renders the photos and their metadata into the output folder.
    pub fn run(self) -> Result<(), ServiceError> {
        let defaults = match &self.config {
            Some(path) => {
                let text = std::fs::read_to_string(path).map_err(|e| EngineError::io(path, e))?;
                json5::from_str::<SimConfig>(&text)
                    .map_err(|e| EngineError::Invalid(format!("{}: {e}", path.display())))?
            }
            None => self.preset.config(),
        };
        let cfg = SimConfig {
            count: self.count,
            seed: self.seed,
            track: self.track || defaults.track,
            out_of_map_fraction: self
                .out_of_map_fraction
                .unwrap_or(defaults.out_of_map_fraction),
            heading_bias_deg: self.heading_bias_deg.unwrap_or(defaults.heading_bias_deg),
            ..defaults
        };
        let map = Map::from_csv(&self.map)?;
        let out = &self.out;
        std::fs::create_dir_all(out).map_err(|e| EngineError::io(out, e))?;
        let pb = progress::bar(self.count as u64, "rendering");
        let photos = simulate(&map, &cfg, out, |done| pb.set_position(done as u64))?;
        pb.finish();
        println!(
            "wrote {} photos and photo_metadata.csv to {}",
            photos.len(),
            out.display()
        );
        if let Some(terrain) = &cfg.terrain {
            // Altitudes are above the take-off: localize needs the terrain and where that was.
            let takeoff = terrain
                .takeoff
                .or_else(|| photos.first().map(|p| p.position));
            if let Some(t) = takeoff {
                println!(
                    "altitudes are above the take-off: localize with --dem {} --altitude-ref \
                     takeoff --takeoff {:.7},{:.7}",
                    terrain.dem.display(),
                    t.lat_deg(),
                    t.lon_deg()
                );
            }
        }
        Ok(())
    }
}

/// `demo`.
#[derive(Args)]
pub struct DemoArgs {
    /// WildNav `map.csv`.
    #[arg(long, default_value = "data/sample/map/map.csv")]
    map: PathBuf,
    /// Dataset folder of real photos replayed after the simulated flight.
    #[arg(long, default_value = "data/sample/real")]
    real: PathBuf,
    /// Output folder.
    #[arg(long, default_value = "out/demo")]
    out: PathBuf,
    /// Frames of the simulated flight.
    #[arg(long, default_value_t = 40)]
    count: usize,
    /// Capture rate in Hz; 0 sends each frame right after the previous answer.
    #[arg(long, default_value_t = 0.0)]
    rate: f64,
}

impl DemoArgs {
    /// Runs [`demo::run`], printing each frame's answer, then the summary and the files.
    pub fn run(self) -> Result<(), ServiceError> {
        let options = DemoOptions {
            map: self.map,
            real: Some(self.real),
            out: self.out,
            count: self.count,
            pacing: if self.rate == 0.0 {
                Pacing::Lockstep
            } else {
                Pacing::Rate(self.rate)
            },
        };
        println!(
            "rendering a {}-frame flight, starting the edge and a drone on loopback...",
            options.count
        );
        let report = demo::run(&options, |row| println!("{}", row.describe()))?;
        println!("{}", wildfix_agent::rows::summary(&report.rows));
        println!("wrote {}", report.csv.display());
        for p in &report.plots {
            println!("wrote {}", p.display());
        }
        Ok(())
    }
}
