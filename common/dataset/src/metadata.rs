//! WildNav's `photo_metadata.csv`: one row per photo with what the drone knew when it took
//! it, and the truth kept apart.

use std::collections::HashMap;
use std::path::Path;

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
