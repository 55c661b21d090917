//! The `photo_metadata.csv` the simulator writes: WildNav's columns, then the truth.

use std::path::Path;

use wildfix_engine::EngineError;
use wildfix_geo::Heading;

use crate::SimPhoto;

/// Name of the metadata file [`simulate`](crate::simulate()) writes next to the photos.
pub const METADATA_FILE: &str = "photo_metadata.csv";

/// Columns of [`METADATA_FILE`]: WildNav's ten in its order, then the simulator's truth.
pub const METADATA_COLUMNS: [&str; 15] = [
    "Filename",
    "Latitude",
    "Longitude",
    "Altitude",
    "Gimball_Roll",
    "Gimball_Yaw",
    "Gimball_Pitch",
    "Flight_Roll",
    "Flight_Yaw",
    "Flight_Pitch",
    "Hfov_Deg",
    "True_Yaw",
    "True_Altitude",
    "Localizable",
    "Timestamp_s",
];

/// Writes `photos` as [`METADATA_FILE`] into `out_dir`.
pub(crate) fn write_metadata(out_dir: &Path, photos: &[SimPhoto]) -> Result<(), EngineError> {
    let mut csv = METADATA_COLUMNS.join(",");
    csv.push('\n');
    for p in photos {
        csv.push_str(&csv_row(p));
    }
    let path = out_dir.join(METADATA_FILE);
    std::fs::write(&path, csv).map_err(|e| EngineError::io(&path, e))
}

fn csv_row(p: &SimPhoto) -> String {
    format!(
        "{},{:.10},{:.10},{:+.2},{:+.2},{:+.2},{:+.2},+0.00,{:+.2},+0.00,{},{:+.2},{:.2},{},{:.3}\n",
        p.file,
        p.position.lat_deg(),
        p.position.lon_deg(),
        p.reported_altitude.0,
        p.gimbal_roll_deg,
        signed(p.reported_yaw),
        p.gimbal_pitch_deg,
        signed(p.reported_yaw),
        p.hfov_deg,
        signed(p.true_yaw),
        p.true_altitude.0,
        p.localizable,
        p.timestamp_s,
    )
}

/// A heading in WildNav's signed form, `(-180, 180]`.
fn signed(h: Heading) -> f64 {
    let d = h.degrees();
    if d > 180.0 {
        d - 360.0
    } else {
        d
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::simulate;
    use crate::test_support::{heading, small_config, synthetic_map, tmpdir};

    #[test]
    fn metadata_csv_has_wildnav_columns_and_one_row_per_photo() {
        let map = synthetic_map("csv");
        let cfg = small_config();
        let dir = tmpdir("csv-out");
        let mut done = Vec::new();
        let photos = simulate(&map, &cfg, &dir, |n| done.push(n)).unwrap();
        assert_eq!(done, (1..=cfg.count).collect::<Vec<_>>());
        let mut reader = csv::Reader::from_path(dir.join(METADATA_FILE)).unwrap();
        assert_eq!(
            reader.headers().unwrap().iter().collect::<Vec<_>>(),
            METADATA_COLUMNS
        );
        let rows: Vec<csv::StringRecord> = reader.records().map(Result::unwrap).collect();
        assert_eq!(rows.len(), cfg.count);
        for (row, p) in rows.iter().zip(&photos) {
            let num = |c: usize| row[c].parse::<f64>().unwrap();
            assert_eq!(row[0], p.file);
            assert!(dir.join(&p.file).is_file());
            assert!(
                (num(1) - p.position.lat_deg()).abs() < 1e-9
                    && (num(2) - p.position.lon_deg()).abs() < 1e-9
            );
            assert!((num(3) - p.reported_altitude.0).abs() < 1e-9);
            assert!(
                (num(4) - p.gimbal_roll_deg).abs() < 1e-9
                    && (num(6) - p.gimbal_pitch_deg).abs() < 1e-9
            );
            assert!(heading(num(5)).difference(p.reported_yaw).abs() < 1e-6);
            assert!(heading(num(11)).difference(p.true_yaw).abs() < 1e-6);
            // Reported heading carries the bias and at most the noise on top.
            assert!((p.reported_yaw.difference(p.true_yaw) - 15.0).abs() <= 5.0 + 0.01);
            assert!((p.reported_altitude.0 / p.true_altitude.0 - 1.0).abs() <= 0.15 + 1e-3);
            assert!((num(10) - 60.0).abs() < 1e-12 && (num(12) - p.true_altitude.0).abs() < 1e-9);
            assert_eq!(row[13].parse::<bool>().unwrap(), p.localizable);
            assert!((num(14) - p.timestamp_s).abs() < 1e-9);
            assert!(row[3].starts_with('+') && row[6].starts_with('-'));
        }
    }
}
