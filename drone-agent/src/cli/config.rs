//! `fly --config drone.json5`: a flight's options in one file. The file is a JSON5 object
//! keyed by the options' long names (`max-photo-age-s` or `max_photo_age_s`); a string or
//! number is the option's value, `true` a flag, a list a repeated option (`connect`). Its
//! options are put before the command line's, except those the command line gives itself,
//! so clap checks and parses both alike and the command line overrides the file. (No
//! layered-configuration crate: mapping the file onto the same clap arguments keeps one
//! definition of each option, its checks and its help.)

use std::collections::BTreeMap;
use std::ffi::OsString;
use std::path::Path;

use serde::Deserialize;

/// One option's value in the file.
#[derive(Deserialize)]
#[serde(untagged)]
enum Value {
    Flag(bool),
    Number(f64),
    Text(String),
    List(Vec<Value>),
}

/// `args` (the process's, program name first) with the options of the file named by
/// `fly --config FILE` added; unchanged for other commands.
///
/// # Errors
/// When the file cannot be read or is not an object of option values.
pub fn with_file(args: Vec<OsString>) -> Result<Vec<OsString>, String> {
    let Some(fly) = args.iter().position(|a| a == "fly") else {
        return Ok(args);
    };
    let given: Vec<String> = args[fly + 1..]
        .iter()
        .filter_map(|a| a.to_str()?.strip_prefix("--"))
        .map(|a| a.split('=').next().unwrap_or(a).to_owned())
        .collect();
    let file = args[fly + 1..].iter().enumerate().find_map(|(i, a)| {
        let a = a.to_str()?;
        match a.strip_prefix("--config") {
            Some("") => args.get(fly + 2 + i).cloned(),
            Some(v) => v.strip_prefix('=').map(OsString::from),
            None => None,
        }
    });
    let Some(file) = file else {
        return Ok(args);
    };
    let from_file = options(Path::new(&file), &given)?;
    let mut out = args[..=fly].to_vec();
    out.extend(from_file);
    out.extend_from_slice(&args[fly + 1..]);
    Ok(out)
}

/// The file's options as arguments, leaving out those in `given`.
fn options(file: &Path, given: &[String]) -> Result<Vec<OsString>, String> {
    let text = std::fs::read_to_string(file).map_err(|e| format!("{}: {e}", file.display()))?;
    let table: BTreeMap<String, Value> =
        json5::from_str(&text).map_err(|e| format!("{}: {e}", file.display()))?;
    let mut out = Vec::new();
    for (key, value) in table {
        let name = key.replace('_', "-");
        if name == "config" {
            return Err(format!(
                "{}: a config file cannot name another",
                file.display()
            ));
        }
        if given.contains(&name) {
            continue;
        }
        let values = match value {
            Value::List(values) => values,
            value => vec![value],
        };
        for value in values {
            match value {
                Value::Flag(false) => {}
                Value::Flag(true) => out.push(format!("--{name}").into()),
                Value::Number(n) => {
                    out.extend([format!("--{name}"), n.to_string()].map(Into::into))
                }
                Value::Text(s) => out.extend([format!("--{name}"), s].map(Into::into)),
                Value::List(_) => {
                    return Err(format!("{}: {key}: a list of lists", file.display()));
                }
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_command_line_overrides_the_file() {
        let dir = tempfile::tempdir().expect("dir");
        let file = dir.path().join("drone.json5");
        std::fs::write(
            &file,
            "// a flight\n{ id: 'uav1', connect: ['tcp/a:7447', 'tcp/b:7447'], rate: 2,\n \
             max_photo_age_s: 1.5, allow_outside_paths: false, out: 'fixes.csv', }",
        )
        .expect("write");
        let args = |s: &str| s.split(' ').map(OsString::from).collect::<Vec<_>>();
        let got = with_file(args(&format!(
            "drone-agent fly --config {} --rate 5 --out=x.csv",
            file.display()
        )))
        .expect("expanded");
        let got: Vec<&str> = got.iter().map(|a| a.to_str().expect("utf-8")).collect();
        assert_eq!(
            got[..10],
            [
                "drone-agent",
                "fly",
                "--connect",
                "tcp/a:7447",
                "--connect",
                "tcp/b:7447",
                "--id",
                "uav1",
                "--max-photo-age-s",
                "1.5"
            ]
        );
        assert_eq!(got[10..12], ["--config", &*file.display().to_string()]);
        assert_eq!(got[12..], ["--rate", "5", "--out=x.csv"]);
        assert_eq!(
            with_file(args("drone-agent replay --rate 1")).expect("as is"),
            args("drone-agent replay --rate 1")
        );
    }

    #[test]
    fn the_sample_flight_file_is_a_fly_command_line() {
        use clap::Parser;
        let sample = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/drone.json5");
        let args = with_file(
            ["drone-agent", "fly", "--config", sample]
                .map(OsString::from)
                .to_vec(),
        )
        .expect("expanded");
        let cli = crate::cli::Cli::try_parse_from(args).expect("a fly command line");
        assert!(matches!(cli.command, crate::cli::Command::Fly(_)));
    }
}
