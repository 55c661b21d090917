//! A vision fix as NMEA 0183 `GGA` and `RMC` sentences, for autopilots and tools that take an
//! NMEA GPS. Talker `GP`; altitude is left empty (a photo fix is horizontal only).

use super::gps_input::TimedFix;

const KNOTS_PER_MPS: f64 = 1.943_844_5;

/// The `GGA` and `RMC` sentences of `fix`, each with its checksum and `\r\n`.
/// `satellites` and `hdop` follow the `GPS_INPUT` conventions (see [`super::gps_input`]).
pub fn sentences(fix: &TimedFix, satellites: u8, hdop: f64) -> [String; 2] {
    let p = &fix.position;
    let time = UtcTime::from_unix_us(fix.time_us);
    let (lat, ns) = angle(p.point.lat_deg(), 2, 'N', 'S');
    let (lon, ew) = angle(p.point.lon_deg(), 3, 'E', 'W');
    let hms = time.hms();
    // Quality 1 (GPS fix): readers treat other codes (6 = estimated) as no fix.
    let gga = format!("GPGGA,{hms},{lat},{ns},{lon},{ew},1,{satellites:02},{hdop:.1},,M,,M,,");
    let (speed_kn, course) = match p.velocity {
        Some(v) => (
            v.east_mps.hypot(v.north_mps) * KNOTS_PER_MPS,
            format!(
                "{:.1}",
                v.east_mps.atan2(v.north_mps).to_degrees().rem_euclid(360.0)
            ),
        ),
        None => (0.0, String::new()),
    };
    let rmc = format!(
        "GPRMC,{hms},A,{lat},{ns},{lon},{ew},{speed_kn:.2},{course},{},,,A",
        time.ddmmyy()
    );
    [framed(&gga), framed(&rmc)]
}

/// `$body*CS\r\n` with the XOR checksum of the body.
pub fn framed(body: &str) -> String {
    let checksum = body.bytes().fold(0u8, |acc, b| acc ^ b);
    format!("${body}*{checksum:02X}\r\n")
}

/// `ddmm.mmmmm` (or `dddmm.mmmmm`) and the hemisphere letter.
fn angle(deg: f64, degree_digits: usize, positive: char, negative: char) -> (String, char) {
    let hemisphere = if deg < 0.0 { negative } else { positive };
    let abs = deg.abs();
    let mut whole = abs.trunc();
    let mut minutes = ((abs - whole) * 60.0 * 1e5).round() / 1e5;
    // Rounding can carry into the next degree.
    if minutes >= 60.0 {
        whole += 1.0;
        minutes -= 60.0;
    }
    (
        format!("{:0degree_digits$}{minutes:08.5}", whole as u32),
        hemisphere,
    )
}

/// A UTC date and time of day, from Unix time.
struct UtcTime {
    year: i64,
    month: u32,
    day: u32,
    seconds_of_day: f64,
}

impl UtcTime {
    fn from_unix_us(us: u64) -> Self {
        let secs = us / 1_000_000;
        let days = (secs / 86_400) as i64;
        let (year, month, day) = civil_from_days(days);
        Self {
            year,
            month,
            day,
            seconds_of_day: (secs % 86_400) as f64 + (us % 1_000_000) as f64 / 1e6,
        }
    }

    fn hms(&self) -> String {
        let s = self.seconds_of_day;
        let h = (s / 3600.0).floor();
        let m = ((s - h * 3600.0) / 60.0).floor();
        format!(
            "{:02}{:02}{:05.2}",
            h as u32,
            m as u32,
            s - h * 3600.0 - m * 60.0
        )
    }

    fn ddmmyy(&self) -> String {
        format!("{:02}{:02}{:02}", self.day, self.month, self.year % 100)
    }
}

/// Year, month and day of a count of days since 1970-01-01 (H. Hinnant's algorithm).
fn civil_from_days(days: i64) -> (i64, u32, u32) {
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let month = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    let year = yoe + era * 400 + i64::from(month <= 2);
    (year, month, day)
}

#[cfg(test)]
mod tests {
    use super::*;
    use wildfix_protocol::{Degrees, LatLon, Metres, Position, Velocity};

    #[test]
    fn checksum_of_a_textbook_sentence() {
        // The classic example GGA sentence, with its published checksum.
        assert_eq!(
            framed("GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,"),
            "$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*47\r\n"
        );
    }

    #[test]
    fn sentences_of_a_fix() {
        let fix = TimedFix {
            // 2024-02-29T12:35:19.25Z
            time_us: 1_709_210_119_250_000,
            position: Position {
                point: LatLon::new(48.1173, -11.516_666_7).unwrap(),
                horizontal_error: Metres(2.0),
                heading: Degrees(0.0),
                velocity: Some(Velocity {
                    east_mps: 0.0,
                    north_mps: -1.0,
                }),
                inliers: 100,
                confidence: 0.9,
            },
            onboard: false,
        };
        let [gga, rmc] = sentences(&fix, 10, 0.4);
        assert!(
            gga.starts_with("$GPGGA,123519.25,4807.03800,N,01131.00000,W,1,10,0.4,,M,,M,,*"),
            "{gga}"
        );
        assert!(
            rmc.starts_with("$GPRMC,123519.25,A,4807.03800,N,01131.00000,W,1.94,180.0,290224,,,A*"),
            "{rmc}"
        );
        for s in [&gga, &rmc] {
            let body = &s[1..s.find('*').unwrap()];
            assert_eq!(framed(body), *s);
        }
    }

    #[test]
    fn calendar_and_minute_carry() {
        assert_eq!(civil_from_days(0), (1970, 1, 1));
        assert_eq!(civil_from_days(19_782), (2024, 2, 29));
        assert_eq!(angle(10.999_999_999, 2, 'N', 'S').0, "1100.00000");
    }
}
