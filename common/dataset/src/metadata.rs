//! WildNav's `photo_metadata.csv`: one row per photo with what the drone knew when it took
//! it, and the truth kept apart.

use std::collections::HashMap;
use std::fs::File;
use std::path::{Path, PathBuf};

use wildfix_geo::{LatLon, Metres, Prior};

use crate::DatasetError;

/// One row of `photo_metadata.csv`. Missing or unparsable values are `None`; truth columns are
/// kept apart and are never read by the localizer.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PhotoMeta {
    /// Image file name, relative to the images folder.
    pub filename: String,
    /// Ground truth position (evaluation only).
    pub truth: Option<LatLon>,
    /// Altitude above ground in metres.
    pub altitude: Option<f64>,
    /// Gimbal yaw: absolute camera heading, degrees clockwise from north.
    pub gimbal_yaw: Option<f64>,
    /// Gimbal pitch, -90 = nadir.
    pub gimbal_pitch: Option<f64>,
    /// Gimbal roll.
    pub gimbal_roll: Option<f64>,
    /// Horizontal field of view, when the file carries one (`Hfov_Deg` column).
    pub hfov_deg: Option<f64>,
    /// Position prior from `Prior_Lat,Prior_Lon,Prior_Radius_m` columns, when present.
    pub prior: Option<Prior>,
    /// Capture time in seconds (`Timestamp_s` column), for tracking along a sequence.
    pub timestamp_s: Option<f64>,
}

/// The usual name of a dataset's metadata file, next to its photos.
pub const METADATA_FILE: &str = "photo_metadata.csv";

/// The columns [`MetadataWriter`] writes before its extra ones: WildNav's ten in its order,
/// then what [`read_photo_metadata`] reads besides them.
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
    "Prior_Lat",
    "Prior_Lon",
    "Prior_Radius_m",
    "Timestamp_s",
];

/// Writes a `photo_metadata.csv` that WildNav's tools and [`read_photo_metadata`] read: one
/// row per [`PhotoMeta`], then the writer's extra columns (a simulator's truth, say). The
/// camera is taken to be gimbal-stabilised: the flight yaw is written as the gimbal's, the
/// flight roll and pitch as level. Values absent from a row are empty fields.
pub struct MetadataWriter {
    path: PathBuf,
    writer: csv::Writer<File>,
    extra: usize,
}

impl MetadataWriter {
    /// Creates (or truncates) `path` with [`METADATA_COLUMNS`] and `extra_columns`.
    ///
    /// # Errors
    /// [`DatasetError::Io`] when the file cannot be written.
    pub fn create(path: &Path, extra_columns: &[&str]) -> Result<Self, DatasetError> {
        let file = File::create(path).map_err(|e| DatasetError::io(path, e))?;
        let mut writer = csv::Writer::from_writer(file);
        writer
            .write_record(METADATA_COLUMNS.iter().chain(extra_columns))
            .map_err(|e| DatasetError::csv(path, e))?;
        Ok(Self {
            path: path.to_path_buf(),
            writer,
            extra: extra_columns.len(),
        })
    }

    /// Appends the row of `meta` with one value per extra column.
    ///
    /// # Errors
    /// [`DatasetError::Invalid`] when `extra` does not match the extra columns,
    /// [`DatasetError::Io`] when the file cannot be written.
    pub fn write(&mut self, meta: &PhotoMeta, extra: &[String]) -> Result<(), DatasetError> {
        if extra.len() != self.extra {
            return Err(DatasetError::invalid(
                &self.path,
                format!(
                    "{} extra values for {} extra columns",
                    extra.len(),
                    self.extra
                ),
            ));
        }
        let signed = |v: Option<f64>| v.map(|v| format!("{:+.2}", v));
        let fixed = |v: Option<f64>, decimals: usize| v.map(|v| format!("{v:.decimals$}"));
        // WildNav writes headings in (-180, 180].
        let yaw =
            meta.gimbal_yaw
                .map(|y| y.rem_euclid(360.0))
                .map(|y| if y > 180.0 { y - 360.0 } else { y });
        let fields = [
            Some(meta.filename.clone()),
            fixed(meta.truth.map(|t| t.lat_deg()), 10),
            fixed(meta.truth.map(|t| t.lon_deg()), 10),
            signed(meta.altitude),
            signed(meta.gimbal_roll),
            signed(yaw),
            signed(meta.gimbal_pitch),
            signed(Some(0.0)),
            signed(yaw),
            signed(Some(0.0)),
            meta.hfov_deg.map(|h| h.to_string()),
            fixed(meta.prior.map(|p| p.centre.lat_deg()), 10),
            fixed(meta.prior.map(|p| p.centre.lon_deg()), 10),
            fixed(meta.prior.map(|p| p.radius.0), 2),
            fixed(meta.timestamp_s, 3),
        ];
        let record = fields
            .into_iter()
            .map(Option::unwrap_or_default)
            .chain(extra.iter().cloned());
        self.writer
            .write_record(record)
            .map_err(|e| DatasetError::csv(&self.path, e))
    }

    /// Flushes the file: an error on the implicit flush at drop would be lost.
    ///
    /// # Errors
    /// [`DatasetError::Io`] when the file cannot be written.
    pub fn finish(mut self) -> Result<(), DatasetError> {
        self.writer
            .flush()
            .map_err(|e| DatasetError::io(&self.path, e))
    }
}

/// Reads WildNav's `photo_metadata.csv`
/// (`Filename,Latitude,Longitude,Altitude,Gimball_Roll,Gimball_Yaw,Gimball_Pitch,Flight_Roll,Flight_Yaw,Flight_Pitch`).
/// Columns are found by name, so extra columns (the simulator's `Hfov_Deg`, priors) are welcome.
pub fn read_photo_metadata(path: &Path) -> Result<Vec<PhotoMeta>, DatasetError> {
    let text = std::fs::read_to_string(path).map_err(|e| DatasetError::io(path, e))?;
    let mut reader = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .flexible(true)
        .from_reader(text.as_bytes());
    let bad = |why: String| DatasetError::invalid(path, why);
    let header: HashMap<String, usize> = reader
        .headers()
        .map_err(|e| bad(e.to_string()))?
        .iter()
        .enumerate()
        .map(|(i, h)| (h.trim_matches('"').to_ascii_lowercase(), i))
        .collect();
    let col = |name: &str| header.get(&name.to_ascii_lowercase()).copied();
    let file_col = col("Filename").ok_or_else(|| bad("no Filename column".into()))?;
    let mut out = Vec::new();
    for (i, record) in reader.records().enumerate() {
        let record = record.map_err(|e| bad(format!("line {}: {e}", i + 2)))?;
        let num = |name: &str| -> Option<f64> {
            let v = record.get(col(name)?)?.trim_matches('"');
            v.parse::<f64>().ok().filter(|v| v.is_finite())
        };
        let filename = record
            .get(file_col)
            .unwrap_or("")
            .trim_matches('"')
            .to_string();
        if filename.is_empty() {
            continue;
        }
        let truth = match (num("Latitude"), num("Longitude")) {
            (Some(lat), Some(lon)) => LatLon::new(lat, lon).ok(),
            _ => None,
        };
        let prior = match (num("Prior_Lat"), num("Prior_Lon"), num("Prior_Radius_m")) {
            (Some(lat), Some(lon), Some(r)) if r > 0.0 => {
                LatLon::new(lat, lon).ok().map(|centre| Prior {
                    centre,
                    radius: Metres(r),
                })
            }
            _ => None,
        };
        out.push(PhotoMeta {
            filename,
            truth,
            altitude: num("Altitude"),
            gimbal_yaw: num("Gimball_Yaw"),
            gimbal_pitch: num("Gimball_Pitch"),
            gimbal_roll: num("Gimball_Roll"),
            hfov_deg: num("Hfov_Deg"),
            prior,
            timestamp_s: num("Timestamp_s"),
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn written_metadata_reads_back() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(METADATA_FILE);
        let full = PhotoMeta {
            filename: "a.jpg".into(),
            truth: LatLon::new(60.4032416667, 22.4621333333).ok(),
            altitude: Some(119.98),
            gimbal_yaw: Some(355.3),
            gimbal_pitch: Some(-90.3),
            gimbal_roll: Some(0.0),
            hfov_deg: Some(73.7),
            prior: Some(Prior {
                centre: LatLon::new(60.4, 22.46).unwrap(),
                radius: Metres(250.0),
            }),
            timestamp_s: Some(12.5),
        };
        let bare = PhotoMeta {
            filename: "b.jpg".into(),
            ..PhotoMeta::default()
        };
        let mut writer = MetadataWriter::create(&path, &["True_Yaw"]).unwrap();
        writer.write(&full, &["3.0".into()]).unwrap();
        writer.write(&bare, &[String::new()]).unwrap();
        assert!(
            writer.write(&bare, &[]).is_err(),
            "one value per extra column"
        );
        writer.finish().unwrap();
        let back = read_photo_metadata(&path).unwrap();
        assert_eq!(back[1], bare);
        let a = &back[0];
        assert_eq!(a.gimbal_yaw, Some(-4.7), "written signed, as WildNav does");
        assert_eq!(
            (a.altitude, a.hfov_deg, a.timestamp_s),
            (Some(119.98), Some(73.7), Some(12.5))
        );
        assert_eq!(a.prior, full.prior);
        assert!(a.truth.unwrap().haversine(full.truth.unwrap()).0 < 1e-3);
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.starts_with(&(METADATA_COLUMNS.join(",") + ",True_Yaw\n")));
    }

    #[test]
    fn reads_wildnav_metadata_and_extra_columns() {
        let dir = std::env::temp_dir().join(format!("wildfix-photo-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("photo_metadata.csv");
        std::fs::write(
            &p,
            "Filename,Latitude,Longitude,Altitude,Gimball_Roll,Gimball_Yaw,Gimball_Pitch,Flight_Roll,Flight_Yaw,Flight_Pitch,Hfov_Deg\n\
             drone_image_1.jpg,60.403241666666666,22.462133333333334,+119.98,+0.00,-4.70,-90.30,-8.50,+1.60,-11.00,80\n\
             b.jpg,,,120,0,nan,-90,0,0,0\n",
        )
        .unwrap();
        let rows = read_photo_metadata(&p).unwrap();
        assert_eq!(rows.len(), 2);
        assert_eq!(rows[0].filename, "drone_image_1.jpg");
        assert!((rows[0].altitude.unwrap() - 119.98).abs() < 1e-9);
        assert!((rows[0].gimbal_yaw.unwrap() + 4.7).abs() < 1e-9);
        assert_eq!(rows[0].hfov_deg, Some(80.0));
        assert!(rows[0].truth.is_some());
        assert_eq!(rows[1].truth, None);
        assert_eq!(rows[1].gimbal_yaw, None, "NaN heading is treated as absent");
    }
}
