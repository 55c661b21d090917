//! A run's fixes as a track for the tools operators have: GeoJSON (QGIS, web maps), KML
//! (Google Earth) and GPX (ground-control and GPS tools), from the same results rows as the
//! CSV. Every row is in the GeoJSON (a no-fix as a feature without geometry, with its reason);
//! KML and GPX hold the fixes, in order, with their error estimate.

use std::fmt::Write as _;
use std::path::Path;

use quick_xml::escape::escape;
use serde_json::{json, Value};
use wildfix_geo::{Fix, UnixMicros};

use crate::{DatasetError, ResultRow};

/// The file formats of a track.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrackFormat {
    /// RFC 7946 GeoJSON: a FeatureCollection.
    GeoJson,
    /// OGC KML 2.2.
    Kml,
    /// GPX 1.1.
    Gpx,
}

impl TrackFormat {
    /// The format a file name asks for by its extension (`.geojson`/`.json`, `.kml`, `.gpx`).
    pub fn from_path(path: &Path) -> Option<Self> {
        let ext = path.extension()?.to_str()?.to_ascii_lowercase();
        match ext.as_str() {
            "geojson" | "json" => Some(Self::GeoJson),
            "kml" => Some(Self::Kml),
            "gpx" => Some(Self::Gpx),
            _ => None,
        }
    }
}

/// Writes `rows` as a track named `name` to `path` in `format`.
///
/// # Errors
/// [`DatasetError::Io`] when the file cannot be written.
pub fn write_track(
    path: &Path,
    format: TrackFormat,
    name: &str,
    rows: &[ResultRow],
) -> Result<(), DatasetError> {
    let text = match format {
        TrackFormat::GeoJson => geojson(name, rows),
        TrackFormat::Kml => kml(name, rows),
        TrackFormat::Gpx => gpx(name, rows),
    };
    std::fs::write(path, text).map_err(|e| DatasetError::io(path, e))
}

/// Writes `rows` to `path` in the format its extension names.
///
/// # Errors
/// [`DatasetError::Invalid`] for an extension that names no track format,
/// [`DatasetError::Io`] when the file cannot be written.
pub fn write_track_file(path: &Path, name: &str, rows: &[ResultRow]) -> Result<(), DatasetError> {
    let format = TrackFormat::from_path(path).ok_or_else(|| {
        DatasetError::invalid(path, "a track file ends in .geojson, .json, .kml or .gpx")
    })?;
    write_track(path, format, name, rows)
}

/// RFC 3339 UTC time, to the millisecond.
fn rfc3339(t: UnixMicros) -> Option<String> {
    use chrono::{Datelike, Timelike};
    let t = chrono::DateTime::from_timestamp_micros(i64::try_from(t.0).ok()?)?;
    Some(format!(
        "{:04}-{:02}-{:02}T{:02}:{:02}:{:02}.{:03}Z",
        t.year(),
        t.month(),
        t.day(),
        t.hour(),
        t.minute(),
        t.second(),
        t.timestamp_subsec_millis()
    ))
}

/// The fixes of `rows`, in order.
fn fixes(rows: &[ResultRow]) -> impl Iterator<Item = (&ResultRow, &Fix)> {
    rows.iter().filter_map(|r| Some((r, r.fix()?)))
}

fn geojson(name: &str, rows: &[ResultRow]) -> String {
    let mut features: Vec<Value> = rows
        .iter()
        .map(|r| {
            let fix = r.fix();
            json!({
                "type": "Feature",
                "geometry": fix.map(|f| json!({
                    "type": "Point",
                    "coordinates": [f.position.lon_deg(), f.position.lat_deg()],
                })),
                "properties": {
                    "filename": r.filename,
                    "fix": fix.is_some(),
                    "error_estimate_m": fix.map(|f| f.error_estimate.0),
                    "confidence": fix.map(|f| f.confidence),
                    "heading_deg": fix.map(|f| f.heading.degrees()),
                    "inliers": fix.map(|f| f.inliers),
                    "reason": r.result.as_ref().err(),
                    "latency_ms": r.latency.as_secs_f64() * 1e3,
                    "error_m": r.error_m(),
                    "time": r.captured_at.and_then(rfc3339),
                },
            })
        })
        .collect();
    let line: Vec<Value> = fixes(rows)
        .map(|(_, f)| json!([f.position.lon_deg(), f.position.lat_deg()]))
        .collect();
    if line.len() >= 2 {
        features.push(json!({
            "type": "Feature",
            "geometry": { "type": "LineString", "coordinates": line },
            "properties": { "name": name, "fixes": line.len() },
        }));
    }
    let collection = json!({ "type": "FeatureCollection", "name": name, "features": features });
    format!("{collection:#}\n")
}

fn kml(name: &str, rows: &[ResultRow]) -> String {
    let mut out = String::from(
        "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n<kml xmlns=\"http://www.opengis.net/kml/2.2\">\n<Document>\n",
    );
    let _ = writeln!(out, "<name>{}</name>", escape(name));
    let mut line = Vec::new();
    for (r, f) in fixes(rows) {
        let (lon, lat) = (f.position.lon_deg(), f.position.lat_deg());
        line.push(format!("{lon:.7},{lat:.7},0"));
        let when = r
            .captured_at
            .and_then(rfc3339)
            .map_or_else(String::new, |t| {
                format!("<TimeStamp><when>{t}</when></TimeStamp>")
            });
        let _ = writeln!(
            out,
            "<Placemark><name>{}</name>{when}<description>error estimate {:.1} m, confidence {:.2}, {} inliers</description><Point><coordinates>{lon:.7},{lat:.7},0</coordinates></Point></Placemark>",
            escape(r.filename.as_str()),
            f.error_estimate.0,
            f.confidence,
            f.inliers,
        );
    }
    if line.len() >= 2 {
        let _ = writeln!(
            out,
            "<Placemark><name>{}</name><LineString><tessellate>1</tessellate><coordinates>{}</coordinates></LineString></Placemark>",
            escape(name),
            line.join(" ")
        );
    }
    out.push_str("</Document>\n</kml>\n");
    out
}

fn gpx(name: &str, rows: &[ResultRow]) -> String {
    let mut out = String::from(
        "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n<gpx version=\"1.1\" creator=\"wildfix\" xmlns=\"http://www.topografix.com/GPX/1/1\">\n",
    );
    let _ = writeln!(out, "<trk><name>{}</name><trkseg>", escape(name));
    for (r, f) in fixes(rows) {
        // GPX 1.1 orders a point's children: time, then name, then desc.
        let time = r
            .captured_at
            .and_then(rfc3339)
            .map_or_else(String::new, |t| format!("<time>{t}</time>"));
        let _ = writeln!(
            out,
            "<trkpt lat=\"{:.7}\" lon=\"{:.7}\">{time}<name>{}</name><desc>error estimate {:.1} m, confidence {:.2}</desc></trkpt>",
            f.position.lat_deg(),
            f.position.lon_deg(),
            escape(r.filename.as_str()),
            f.error_estimate.0,
            f.confidence,
        );
    }
    out.push_str("</trkseg></trk>\n</gpx>\n");
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{at, fix_row, miss_row, origin};
    use quick_xml::events::Event;

    fn rows() -> Vec<ResultRow> {
        let mut first = fix_row("a <&> b.jpg", at(0.0, 10.0), Some(origin()), 10);
        first.captured_at = Some(UnixMicros(1_797_406_205_250_000));
        vec![
            first,
            miss_row("miss.jpg", Some(origin()), 20),
            fix_row("c.jpg", at(30.0, 20.0), None, 30),
        ]
    }

    /// An element of an XML document: its name, attributes and text.
    struct Element {
        name: String,
        attrs: Vec<(String, String)>,
        text: String,
    }

    /// Every element of an XML document, checked well-formed.
    fn xml_events(text: &str) -> Vec<Element> {
        let mut reader = quick_xml::Reader::from_str(text);
        let mut out: Vec<Element> = Vec::new();
        // The element whose text is being read: the last one opened and not yet closed.
        let mut open: Option<usize> = None;
        loop {
            match reader.read_event().expect("well-formed XML") {
                Event::End(_) => open = None,
                Event::Start(e) | Event::Empty(e) => {
                    let attrs = e
                        .attributes()
                        .map(|a| {
                            let a = a.unwrap();
                            let value = a
                                .normalized_value(quick_xml::XmlVersion::Implicit1_0)
                                .unwrap()
                                .into_owned();
                            (String::from_utf8(a.key.as_ref().to_vec()).unwrap(), value)
                        })
                        .collect();
                    let name = String::from_utf8(e.name().as_ref().to_vec()).unwrap();
                    out.push(Element {
                        name,
                        attrs,
                        text: String::new(),
                    });
                    open = Some(out.len() - 1);
                }
                Event::Text(t) => {
                    if let Some(i) = open {
                        out[i].text.push_str(&t.decode().unwrap());
                    }
                }
                // Entities come as their own events; ours are the predefined ones.
                Event::GeneralRef(r) => {
                    let entity = r.decode().unwrap();
                    let text = quick_xml::escape::resolve_predefined_entity(&entity)
                        .expect("a predefined entity");
                    if let Some(i) = open {
                        out[i].text.push_str(text);
                    }
                }
                Event::Eof => break,
                _ => {}
            }
        }
        out
    }

    #[test]
    fn geojson_has_every_row_and_the_line_lon_first() {
        let text = geojson("flight 1", &rows());
        let v: Value = serde_json::from_str(&text).unwrap();
        let features = v["features"].as_array().unwrap();
        assert_eq!(features.len(), 4, "three rows and the line");
        let p = &features[0]["geometry"]["coordinates"];
        let fix = at(0.0, 10.0);
        assert!((p[0].as_f64().unwrap() - fix.lon_deg()).abs() < 1e-12);
        assert!((p[1].as_f64().unwrap() - fix.lat_deg()).abs() < 1e-12);
        assert_eq!(
            features[0]["properties"]["time"],
            "2026-12-16T07:30:05.250Z"
        );
        assert!((features[0]["properties"]["error_m"].as_f64().unwrap() - 10.0).abs() < 0.01);
        assert!(features[1]["geometry"].is_null());
        assert_eq!(
            features[1]["properties"]["reason"],
            "too few inliers (3 < 12)"
        );
        assert_eq!(features[3]["geometry"]["type"], "LineString");
        assert_eq!(features[3]["properties"]["fixes"], 2);
    }

    #[test]
    fn kml_and_gpx_are_well_formed_with_the_fixes_in_order() {
        let kml = xml_events(&kml("flight <1>", &rows()));
        let names: Vec<&str> = kml
            .iter()
            .filter(|e| e.name == "name")
            .map(|e| e.text.as_str())
            .collect();
        assert_eq!(names, ["flight <1>", "a <&> b.jpg", "c.jpg", "flight <1>"]);
        let coords: Vec<&str> = kml
            .iter()
            .filter(|e| e.name == "coordinates")
            .map(|e| e.text.as_str())
            .collect();
        let fix = at(0.0, 10.0);
        assert_eq!(
            coords[0],
            format!("{:.7},{:.7},0", fix.lon_deg(), fix.lat_deg())
        );
        assert_eq!(coords[2].split(' ').count(), 2);
        assert!(kml
            .iter()
            .any(|e| e.name == "when" && e.text == "2026-12-16T07:30:05.250Z"));

        let gpx = xml_events(&gpx("flight <1>", &rows()));
        let points: Vec<&Element> = gpx.iter().filter(|e| e.name == "trkpt").collect();
        assert_eq!(points.len(), 2, "fixes only");
        let lat: f64 = points[0]
            .attrs
            .iter()
            .find(|a| a.0 == "lat")
            .unwrap()
            .1
            .parse()
            .unwrap();
        assert!((lat - fix.lat_deg()).abs() < 1e-7);
        assert!(gpx.iter().any(|e| e.name == "time"));
    }

    #[test]
    fn the_extension_names_the_format() {
        let f = |p: &str| TrackFormat::from_path(Path::new(p));
        assert_eq!(f("t.geojson"), Some(TrackFormat::GeoJson));
        assert_eq!(f("t.JSON"), Some(TrackFormat::GeoJson));
        assert_eq!(f("t.kml"), Some(TrackFormat::Kml));
        assert_eq!(f("t.gpx"), Some(TrackFormat::Gpx));
        assert_eq!(f("t.csv"), None);
        let dir = tempfile::tempdir().unwrap();
        assert!(write_track_file(&dir.path().join("t.txt"), "x", &rows()).is_err());
        write_track_file(&dir.path().join("t.gpx"), "x", &rows()).unwrap();
    }
}
