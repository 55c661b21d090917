//! Progress bars on the terminal for the long steps: extracting map features, rendering photos.

use indicatif::{ProgressBar, ProgressStyle};

use wildfix_engine::engine::{self, EngineConfig};
use wildfix_engine::localizer::Localizer;
use wildfix_engine::EngineError;

/// A bar of `len` steps labelled `what`.
pub fn bar(len: u64, what: &str) -> ProgressBar {
    let pb = ProgressBar::new(len);
    pb.set_style(
        ProgressStyle::with_template("{msg:>12} [{bar:40}] {pos}/{len} {elapsed}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    pb.set_message(what.to_string());
    pb
}

/// A bar for extracting map features, its length known once the engine reports it.
pub fn map_features() -> ProgressBar {
    bar(0, "map features")
}

/// The engine's `(done, total)` progress callback, moving `pb`.
pub fn follow(pb: &ProgressBar) -> impl FnMut(usize, usize) + '_ {
    |done, total| {
        pb.set_length(total as u64);
        pb.set_position(done as u64);
    }
}

/// The engine `config` describes, its map features extracted (from a `map.csv`) under a bar
/// that is cleared after.
pub fn localizer(config: &EngineConfig) -> Result<Localizer, EngineError> {
    let pb = map_features();
    let localizer = engine::build(config, follow(&pb))?;
    pb.finish_and_clear();
    Ok(localizer)
}
