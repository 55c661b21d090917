//! Synthetic ground for where the map has no imagery: fixed value noise, so every view of the
//! same place shows the same forest and fields. The noise is shared with the canopy heights
//! and the weather.

/// Plausible ground where the map has no imagery: forest with crown texture, meadow and bare
/// soil patches, from value noise in metres east (`x`) and south (`y`) of the mosaic corner.
pub(crate) fn terrain(x: f64, y: f64) -> [f32; 3] {
    const FOREST: [f32; 3] = [48.0, 64.0, 38.0];
    const MEADOW: [f32; 3] = [122.0, 124.0, 80.0];
    const SOIL: [f32; 3] = [112.0, 106.0, 92.0];
    let forest = forest_share(x, y);
    let soil = smoothstep(0.62, 0.75, value_noise(x / 45.0, y / 45.0, 3));
    let crowns = value_noise(x / 2.5, y / 2.5, 4);
    let grain = value_noise(x / 0.7, y / 0.7, 5);
    // Fields vary in brightness over tens of metres, forest in crowns of a few metres.
    let patches = value_noise(x / 9.0, y / 9.0, 6);
    let shade = 1.0
        + forest * (crowns - 0.5) * 0.8
        + (1.0 - forest) * (patches - 0.5) * 0.3
        + (grain - 0.5) * 0.25;
    std::array::from_fn(|c| {
        let field = MEADOW[c] + (SOIL[c] - MEADOW[c]) * soil;
        (field + (FOREST[c] - field) * forest) * shade
    })
}

/// How much of the synthetic ground at (`x`, `y`) is forest, in `[0, 1]` (also where its
/// canopy stands, for parallax).
pub(crate) fn forest_share(x: f64, y: f64) -> f32 {
    let cover =
        0.65 * value_noise(x / 70.0, y / 70.0, 1) + 0.35 * value_noise(x / 23.0, y / 23.0, 2);
    smoothstep(0.42, 0.58, cover)
}

/// Smoothly interpolated lattice noise in `[0, 1]`; `salt` picks an independent field. The
/// one noise of the simulator: terrain, canopy heights, clouds and season patches.
pub(crate) fn value_noise(x: f64, y: f64, salt: u64) -> f32 {
    let (xf, yf) = (x.floor(), y.floor());
    let (tx, ty) = (
        smoothstep(0.0, 1.0, (x - xf) as f32),
        smoothstep(0.0, 1.0, (y - yf) as f32),
    );
    let (xi, yi) = (xf as i64, yf as i64);
    let v = |dx: i64, dy: i64| lattice_hash(xi + dx, yi + dy, salt);
    let top = v(0, 0) + (v(1, 0) - v(0, 0)) * tx;
    let bottom = v(0, 1) + (v(1, 1) - v(0, 1)) * tx;
    top + (bottom - top) * ty
}

/// A fixed pseudo-random value in `[0, 1)` per lattice point (splitmix64 finaliser).
fn lattice_hash(x: i64, y: i64, salt: u64) -> f32 {
    let mut h = (x as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (y as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ salt.wrapping_mul(0x1656_67B1_9E37_79F9);
    h ^= h >> 33;
    h = h.wrapping_mul(0xFF51_AFD7_ED55_8CCD);
    h ^= h >> 33;
    h = h.wrapping_mul(0xC4CE_B9FE_1A85_EC53);
    h ^= h >> 33;
    (h >> 40) as f32 / (1u64 << 24) as f32
}

/// 0 below `lo`, 1 above `hi` (either order), smooth in between.
pub(crate) fn smoothstep(lo: f32, hi: f32, v: f32) -> f32 {
    let t = ((v - lo) / (hi - lo)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}
