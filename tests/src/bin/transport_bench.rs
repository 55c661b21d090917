//! Transport benchmark on loopback: what Zenoh adds to a frame's round trip, and the round
//! trip with the engine. `cargo run --release -p tests --bin transport_bench`.
//!
//! Transport overhead = agent send -> fix received, minus the server's own time on the frame
//! (`LatencyBreakdown::total_us`, receipt to reply). It is measured on frames the engine
//! refuses right after decoding (camera at the horizon) carrying a ~150 kB JPEG;
//! end to end is a tracked flight through the real engine.

use std::time::Duration;

use wildfix_agent::replay::{replay, Pacing};
use wildfix_agent::rows::FrameRow;
use wildfix_agent::source::Capture;
use wildfix_edge::service::EdgeServer;
use wildfix_net::free_loopback_endpoint;

use tests::{agent_config, edge_config, sample_flight, sample_localizer};
use wildfix_dataset::summary::percentile;

const OVERHEAD_FRAMES: usize = 200;
const FLIGHT_FRAMES: usize = 30;

fn ms_stats(mut values: Vec<f64>) -> (f64, f64, usize) {
    values.sort_by(f64::total_cmp);
    (
        percentile(&values, 50.0).unwrap_or(f64::NAN),
        percentile(&values, 99.0).unwrap_or(f64::NAN),
        values.len(),
    )
}

/// A capture of about `bytes` bytes of incompressible JPEG data (noise), which the agent
/// sends unchanged because it fits the budget.
/// A frame of about `bytes` bytes: pseudo-random texture (which JPEG cannot shrink much) at the
/// highest quality that fits the budget, with the camera at the horizon so the engine refuses
/// it right after decoding and the round trip is almost all transport.
fn noise_capture(template: &Capture, bytes: usize) -> Result<Capture, String> {
    let mut state = 0x2545_f491_u32;
    let img = image::GrayImage::from_fn(640, 480, |_, _| {
        state ^= state << 13;
        state ^= state >> 17;
        state ^= state << 5;
        image::Luma([(state >> 24) as u8])
    });
    for quality in (20..=95).rev().step_by(5) {
        let mut out = std::io::Cursor::new(Vec::new());
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, quality)
            .encode_image(&img)
            .map_err(|e| e.to_string())?;
        let jpeg = out.into_inner();
        if jpeg.len() <= bytes {
            let mut capture = template.clone();
            capture.jpeg = jpeg;
            capture.meta.prior = None;
            capture.meta.gimbal_pitch = Some(0.0);
            return Ok(capture);
        }
    }
    Err(format!("cannot fit a 640x480 frame into {bytes} B"))
}

fn run() -> Result<(), Box<dyn std::error::Error>> {
    let localizer = std::sync::Arc::new(sample_localizer()?);
    let dir = tempfile::tempdir()?;
    let (_, flight) = sample_flight(dir.path(), FLIGHT_FRAMES, 5)?;
    let endpoint = free_loopback_endpoint()?;
    // Stale after 1 ms, camera at the horizon: overhead frames never reach the matcher.
    let fast = wildfix_edge::config::ServiceConfig {
        stale_after_ms: 1,
        ..edge_config(&endpoint, "bench-fast")
    };
    let server = EdgeServer::start(&fast, localizer.clone())?;
    let frame = noise_capture(&flight[0], 140_000)?;
    let frame_bytes = frame.jpeg.len();
    eprintln!(
        "{OVERHEAD_FRAMES} frames of {frame_bytes} B, then a {FLIGHT_FRAMES}-frame flight..."
    );
    let captures = vec![frame; OVERHEAD_FRAMES];
    let rows = replay(
        &captures,
        &agent_config("bench", &endpoint, Pacing::Lockstep, Duration::from_secs(5)),
        |_| {},
    )?;
    server.shutdown();
    let overhead: Vec<f64> = rows
        .iter()
        .skip(10) // warm-up
        .filter_map(|r: &FrameRow| {
            Some(r.round_trip.as_secs_f64() * 1e3 - r.server?.total_us as f64 / 1e3)
        })
        .collect();
    let rtt_fast: Vec<f64> = rows
        .iter()
        .skip(10)
        .map(|r| r.round_trip.as_secs_f64() * 1e3)
        .collect();

    let endpoint = free_loopback_endpoint()?;
    let server = EdgeServer::start(&edge_config(&endpoint, "bench-engine"), localizer)?;
    let rows = replay(
        &flight,
        &agent_config(
            "bench",
            &endpoint,
            Pacing::Lockstep,
            Duration::from_secs(30),
        ),
        |_| {},
    )?;
    server.shutdown();
    let e2e: Vec<f64> = rows
        .iter()
        .filter(|r| r.is_fix())
        .map(|r| r.round_trip.as_secs_f64() * 1e3)
        .collect();
    let server_ms: Vec<f64> = rows
        .iter()
        .filter(|r| r.is_fix())
        .filter_map(|r| Some(r.server?.total_us as f64 / 1e3))
        .collect();
    let flight_overhead: Vec<f64> = rows
        .iter()
        .filter_map(|r| Some(r.round_trip.as_secs_f64() * 1e3 - r.server?.total_us as f64 / 1e3))
        .collect();

    println!("| measurement (loopback, ms) | p50 | p99 | n |");
    println!("| --- | ---: | ---: | ---: |");
    for (name, values) in [
        (
            format!("transport overhead, {frame_bytes} B frame"),
            overhead,
        ),
        (
            format!("round trip, {frame_bytes} B frame, decode only"),
            rtt_fast,
        ),
        (
            "transport overhead, flight frames".to_owned(),
            flight_overhead,
        ),
        ("server time (engine), fixes".to_owned(), server_ms),
        ("end to end with engine, fixes".to_owned(), e2e),
    ] {
        let (p50, p99, n) = ms_stats(values);
        println!("| {name} | {p50:.2} | {p99:.2} | {n} |");
    }
    Ok(())
}

fn main() -> std::process::ExitCode {
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            std::process::ExitCode::FAILURE
        }
    }
}
