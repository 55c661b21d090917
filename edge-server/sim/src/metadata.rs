//! The `photo_metadata.csv` the simulator writes (with `wildfix-dataset`'s writer):
//! WildNav's columns, then the simulator's truth.

use std::path::Path;

use wildfix_dataset::{DatasetError, MetadataWriter, PhotoMeta, METADATA_FILE};

use crate::SimPhoto;

/// The truth columns after the dataset's: the true heading, altitude (from what `Altitude` is
/// measured from), height above the ground below the drone and field of view, whether the
/// photo can be localized at all, and the conditions it had ([`crate::Conditions`]). The
/// engine never reads them.
pub const TRUTH_COLUMNS: [&str; 9] = [
    "True_Yaw",
    "True_Altitude",
    "True_AGL",
    "Localizable",
    "True_Hfov_Deg",
    "Haze",
    "Cloud",
    "Season",
    "Canopy_Parallax",
];

/// Writes `photos` as [`METADATA_FILE`] into `out_dir`.
pub(crate) fn write_metadata(out_dir: &Path, photos: &[SimPhoto]) -> Result<(), DatasetError> {
    let mut writer = MetadataWriter::create(&out_dir.join(METADATA_FILE), &TRUTH_COLUMNS)?;
    for p in photos {
        let truth = [
            format!("{:+.2}", signed(p.true_yaw.degrees())),
            format!("{:.2}", p.true_altitude.0),
            format!("{:.2}", p.true_agl.0),
            p.localizable.to_string(),
            format!("{:.2}", p.hfov_deg),
            format!("{:.2}", p.conditions.haze),
            format!("{:.2}", p.conditions.cloud),
            format!("{:.2}", p.conditions.season),
            format!("{:.2}", p.conditions.canopy_parallax),
        ];
        writer.write(&p.meta(), &truth)?;
    }
    writer.finish()
}

/// A heading in WildNav's signed form, `(-180, 180]`.
fn signed(d: f64) -> f64 {
    if d > 180.0 {
        d - 360.0
    } else {
        d
    }
}

impl SimPhoto {
    /// What the drone reported for this photo, with its true position as the truth.
    pub fn meta(&self) -> PhotoMeta {
        PhotoMeta {
            filename: self.file.clone(),
            truth: Some(self.position),
            altitude: Some(self.reported_altitude.0),
            gimbal_yaw: Some(self.reported_yaw.degrees()),
            gimbal_pitch: Some(self.gimbal_pitch_deg),
            gimbal_roll: Some(self.gimbal_roll_deg),
            hfov_deg: self.hfov_reported.then_some(self.hfov_deg),
            prior: None,
            timestamp_s: Some(self.timestamp_s),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::simulate;
    use crate::test_support::{heading, small_config, synthetic_map, tmpdir};
    use crate::SimConfig;
    use wildfix_dataset::METADATA_COLUMNS;

    #[test]
    fn metadata_csv_has_wildnav_columns_and_one_row_per_photo() {
        let map = synthetic_map("csv");
        let cfg = small_config();
        let dir = tmpdir("csv-out");
        let mut done = Vec::new();
        let photos = simulate(&map, &cfg, &dir, |n| done.push(n)).unwrap();
        assert_eq!(done, (1..=cfg.count).collect::<Vec<_>>());
        let mut reader = csv::Reader::from_path(dir.join(METADATA_FILE)).unwrap();
        let header: Vec<String> = reader.headers().unwrap().iter().map(String::from).collect();
        assert_eq!(
            header,
            METADATA_COLUMNS
                .iter()
                .chain(&TRUTH_COLUMNS)
                .copied()
                .collect::<Vec<_>>()
        );
        let rows: Vec<csv::StringRecord> = reader.records().map(Result::unwrap).collect();
        assert_eq!(rows.len(), cfg.count);
        let col = |name: &str| header.iter().position(|h| h == name).unwrap();
        for (row, p) in rows.iter().zip(&photos) {
            let num = |name: &str| row[col(name)].parse::<f64>().unwrap();
            assert_eq!(row[0], p.file);
            assert!(dir.join(&p.file).is_file());
            assert!(
                (num("Latitude") - p.position.lat_deg()).abs() < 1e-9
                    && (num("Longitude") - p.position.lon_deg()).abs() < 1e-9
            );
            assert!((num("Altitude") - p.reported_altitude.0).abs() < 1e-9);
            assert!(
                (num("Gimball_Roll") - p.gimbal_roll_deg).abs() < 1e-9
                    && (num("Gimball_Pitch") - p.gimbal_pitch_deg).abs() < 1e-9
            );
            assert!(heading(num("Gimball_Yaw")).difference(p.reported_yaw).abs() < 1e-6);
            assert!(heading(num("True_Yaw")).difference(p.true_yaw).abs() < 1e-6);
            // Reported heading carries the bias and at most the noise on top.
            assert!((p.reported_yaw.difference(p.true_yaw) - 15.0).abs() <= 5.0 + 0.01);
            assert!((p.reported_altitude.0 / p.true_altitude.0 - 1.0).abs() <= 0.15 + 1e-3);
            assert!(
                (num("Hfov_Deg") - 60.0).abs() < 1e-12
                    && (num("True_Altitude") - p.true_altitude.0).abs() < 1e-9
            );
            assert_eq!(
                row[col("Localizable")].parse::<bool>().unwrap(),
                p.localizable
            );
            assert!((num("Timestamp_s") - p.timestamp_s).abs() < 1e-9);
            assert!(
                row[col("Altitude")].starts_with('+') && row[col("Gimball_Pitch")].starts_with('-')
            );
        }
    }

    #[test]
    fn an_unreported_field_of_view_is_left_blank_and_kept_as_truth() {
        let map = synthetic_map("csv-fov");
        let cfg = SimConfig {
            hfov_range_deg: Some((55.0, 65.0)),
            report_hfov: false,
            ..small_config()
        };
        let dir = tmpdir("csv-fov-out");
        let photos = simulate(&map, &cfg, &dir, |_| {}).unwrap();
        let mut reader = csv::Reader::from_path(dir.join(METADATA_FILE)).unwrap();
        let header = reader.headers().unwrap().clone();
        let col = |name: &str| header.iter().position(|h| h == name).unwrap();
        let rows: Vec<csv::StringRecord> = reader.records().map(Result::unwrap).collect();
        let mut fovs = Vec::new();
        for (row, p) in rows.iter().zip(&photos) {
            assert_eq!(&row[col("Hfov_Deg")], "");
            let truth: f64 = row[col("True_Hfov_Deg")].parse().unwrap();
            assert!((truth - p.hfov_deg).abs() < 1e-9 && (55.0..=65.0).contains(&truth));
            fovs.push(truth);
        }
        assert!(
            fovs.iter().any(|&f| (f - fovs[0]).abs() > 0.5),
            "drawn per photo"
        );
        let read = wildfix_dataset::read_photo_metadata(&dir.join(METADATA_FILE)).unwrap();
        assert!(read.iter().all(|m| m.hfov_deg.is_none()));
    }
}
