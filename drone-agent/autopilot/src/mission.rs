//! Mission files: one waypoint per line, `north_m,east_m,up_m` metres from the take-off point,
//! an optional header line, `#` comments.

use std::path::Path;

use wildfix_protocol::Metres;

use super::AutopilotError;
use wildfix_geo::Offset;

/// Parses a mission.
///
/// # Errors
/// The line and what is wrong with it, or an empty mission.
pub fn parse(text: &str) -> Result<Vec<Offset>, String> {
    let mut waypoints = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') || line.starts_with("north") {
            continue;
        }
        let values: Vec<f64> = line
            .split(',')
            .map(|v| v.trim().parse::<f64>().ok().filter(|v| v.is_finite()))
            .collect::<Option<_>>()
            .ok_or_else(|| format!("line {}: not three numbers: {line:?}", i + 1))?;
        let [north, east, up] = values[..] else {
            return Err(format!(
                "line {}: want north_m,east_m,up_m: {line:?}",
                i + 1
            ));
        };
        waypoints.push(Offset {
            north: Metres(north),
            east: Metres(east),
            up: Metres(up),
        });
    }
    if waypoints.is_empty() {
        return Err("no waypoints".into());
    }
    Ok(waypoints)
}

/// Reads and parses a mission file.
///
/// # Errors
/// [`AutopilotError::Mission`] when it cannot be read or parsed.
pub fn load(path: &Path) -> Result<Vec<Offset>, AutopilotError> {
    let error = |why: String| AutopilotError::Mission {
        path: path.to_path_buf(),
        why,
    };
    parse(&std::fs::read_to_string(path).map_err(|e| error(e.to_string()))?).map_err(error)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_and_rejects() {
        let m = parse("north_m,east_m,up_m\n# square\n1,0,1.5\n 1 , 1 , 1.5 \n").unwrap();
        assert_eq!(m.len(), 2);
        assert_eq!(m[1].east, Metres(1.0));
        assert!(parse("1,2\n").unwrap_err().contains("line 1"));
        assert!(parse("1,x,2\n").is_err());
        assert!(parse("1,nan,2\n").is_err());
        assert!(parse("# nothing\n").is_err());
    }
}
