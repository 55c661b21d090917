//! What a camera writes into its JPEGs: the field of view and capture time (EXIF), DJI's
//! attitude and altitude (XMP) and the GNSS position (EXIF GPS, the truth of a DJI folder).

use wildfix_geo::LatLon;

use crate::PhotoMeta;

/// Horizontal field of view from EXIF (`FocalLengthIn35mmFilm`), when the bytes are a JPEG with it.
pub fn exif_hfov_deg(bytes: &[u8]) -> Option<f64> {
    let exif = exif::Reader::new()
        .read_from_container(&mut std::io::Cursor::new(bytes))
        .ok()?;
    let field = exif.get_field(exif::Tag::FocalLengthIn35mmFilm, exif::In::PRIMARY)?;
    let f35 = f64::from(field.value.get_uint(0)?);
    // A 35 mm frame is 36 mm wide.
    (f35 > 0.0).then(|| 2.0 * (18.0 / f35).atan().to_degrees())
}

/// When a JPEG was taken, microseconds since the Unix epoch: its EXIF `DateTimeOriginal`
/// with `SubSecTimeOriginal` and `OffsetTimeOriginal` when present (without an offset the
/// camera clock is taken to be UTC). `None` without a readable capture time.
pub fn exif_capture_time_us(bytes: &[u8]) -> Option<u64> {
    let exif = exif::Reader::new()
        .read_from_container(&mut std::io::Cursor::new(bytes))
        .ok()?;
    let ascii = |tag| match exif.get_field(tag, exif::In::PRIMARY).map(|f| &f.value) {
        Some(exif::Value::Ascii(v)) => v.first().cloned(),
        _ => None,
    };
    let mut time = exif::DateTime::from_ascii(&ascii(exif::Tag::DateTimeOriginal)?).ok()?;
    // A malformed sub-second or offset leaves that part out, as if absent.
    if let Some(subsec) = ascii(exif::Tag::SubSecTimeOriginal) {
        let _ = time.parse_subsec(&subsec);
    }
    if let Some(offset) = ascii(exif::Tag::OffsetTimeOriginal) {
        let _ = time.parse_offset(&offset);
    }
    unix_us(&time)
}

/// An EXIF date and time as microseconds since the Unix epoch.
fn unix_us(t: &exif::DateTime) -> Option<u64> {
    let local = chrono::NaiveDate::from_ymd_opt(t.year.into(), t.month.into(), t.day.into())?
        .and_hms_nano_opt(
            t.hour.into(),
            t.minute.into(),
            t.second.into(),
            t.nanosecond.unwrap_or(0),
        )?;
    let utc = local - chrono::TimeDelta::minutes(t.offset.unwrap_or(0).into());
    u64::try_from(utc.and_utc().timestamp_micros()).ok()
}

/// The metadata of a DJI JPEG named `filename`: altitude, gimbal attitude (the flight yaw
/// when the gimbal's is missing) from its XMP, field of view from EXIF and the truth from
/// its EXIF GPS position. Missing tags stay `None`; the edge then answers with the reason.
pub fn dji_metadata(filename: String, bytes: &[u8]) -> PhotoMeta {
    let xmp = |name: &str| {
        xmp_attribute(bytes, name)
            .and_then(|v| v.trim_start_matches('+').parse::<f64>().ok())
            .filter(|v| v.is_finite())
    };
    PhotoMeta {
        filename,
        truth: exif_gps(bytes),
        altitude: xmp("RelativeAltitude"),
        gimbal_yaw: xmp("GimbalYawDegree").or_else(|| xmp("FlightYawDegree")),
        gimbal_pitch: xmp("GimbalPitchDegree"),
        gimbal_roll: xmp("GimbalRollDegree"),
        hfov_deg: exif_hfov_deg(bytes),
        ..PhotoMeta::default()
    }
}

/// The value of the XMP attribute `drone-dji:<name>="..."` in a JPEG, found by scanning the
/// bytes: DJI writes its XMP packet as plain text in an APP1 segment, so no XML parser is needed.
pub fn xmp_attribute(bytes: &[u8], name: &str) -> Option<String> {
    let needle = format!("drone-dji:{name}=\"");
    let start = find(bytes, needle.as_bytes())? + needle.len();
    let len = bytes
        .get(start..)?
        .iter()
        .take(64)
        .position(|&b| b == b'"')?;
    std::str::from_utf8(&bytes[start..start + len])
        .ok()
        .map(str::to_owned)
}

fn find(haystack: &[u8], needle: &[u8]) -> Option<usize> {
    haystack.windows(needle.len()).position(|w| w == needle)
}

/// The EXIF GPS position of a JPEG, when it has one.
fn exif_gps(bytes: &[u8]) -> Option<LatLon> {
    let exif = exif::Reader::new()
        .read_from_container(&mut std::io::Cursor::new(bytes))
        .ok()?;
    let coordinate = |value: exif::Tag, reference: exif::Tag, negative: u8| -> Option<f64> {
        let field = exif.get_field(value, exif::In::PRIMARY)?;
        let exif::Value::Rational(parts) = &field.value else {
            return None;
        };
        let [d, m, s] = parts.as_slice() else {
            return None;
        };
        let deg = d.to_f64() + m.to_f64() / 60.0 + s.to_f64() / 3600.0;
        let sign = match exif
            .get_field(reference, exif::In::PRIMARY)
            .map(|f| &f.value)
        {
            Some(exif::Value::Ascii(v)) if v.first().and_then(|s| s.first()) == Some(&negative) => {
                -1.0
            }
            _ => 1.0,
        };
        Some(sign * deg)
    };
    let lat = coordinate(exif::Tag::GPSLatitude, exif::Tag::GPSLatitudeRef, b'S')?;
    let lon = coordinate(exif::Tag::GPSLongitude, exif::Tag::GPSLongitudeRef, b'W')?;
    LatLon::new(lat, lon).ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_dji_xmp_attributes() {
        let mut bytes = vec![0xFF, 0xD8];
        bytes.extend_from_slice(
            br#"<rdf:Description drone-dji:RelativeAltitude="+119.98" drone-dji:GimbalYawDegree="-4.70" drone-dji:GimbalPitchDegree="-90.30" drone-dji:GimbalRollDegree="+0.00" drone-dji:FlightYawDegree="+1.60"/>"#,
        );
        let c = dji_metadata("a.jpg".into(), &bytes);
        assert_eq!(c.altitude, Some(119.98));
        assert_eq!(c.gimbal_yaw, Some(-4.7));
        assert_eq!(c.gimbal_pitch, Some(-90.3));
        assert_eq!(c.gimbal_roll, Some(0.0));
        assert_eq!(c.truth, None);
        assert_eq!(xmp_attribute(b"drone-dji:X=\"unterminated", "X"), None);
    }

    #[test]
    fn exif_times_become_unix_time() {
        let mut t = exif::DateTime::from_ascii(b"2026:12:16 07:30:05").unwrap();
        assert_eq!(unix_us(&t), Some(1_797_406_205_000_000));
        t.parse_subsec(b"25").unwrap();
        t.parse_offset(b"+02:00").unwrap();
        assert_eq!(unix_us(&t), Some(1_797_406_205_250_000 - 7_200_000_000));
        t.month = 13;
        assert_eq!(unix_us(&t), None);
        assert_eq!(exif_capture_time_us(b"not a jpeg"), None);
    }
}
