#!/usr/bin/env python3
"""Map-source test fixtures made by GDAL, for tests/tests/map_sources.rs.

Usage: .cache/venv-tests/bin/python scripts/map_fixtures.py OUT_DIR
(the venv comes from scripts/setup-python-tests.sh: rasterio, whose wheel carries GDAL and
PROJ, and mercantile). Every raster below is georeferenced, warped, tiled and encoded by GDAL,
and every number in reference.json is computed by GDAL/PROJ (or mercantile for tile maths),
so the Rust readers are checked against GDAL, not against our own writer. Deterministic: no
random input, single-threaded warps, no timestamps; a rerun writes the same bytes.
Nothing is written outside OUT_DIR (intermediates live in GDAL's /vsimem/). Any failed
self-check raises, so the exit status is non-zero.

Input: data/sample/map/map.csv (WildNav: Filename,Top_left_lat,Top_left_lon,
Bottom_right_lat,Bottom_right_long), 5 north-up JPEG tiles whose pixels are linear in lat and
lon between the corners; the missing tile 04 leaves a hole in the south-east quadrant.

Outputs (all under OUT_DIR):
  sample_4326.tif            the mosaic as one GeoTIFF, EPSG:4326, north-up, its grid exactly
                             map.csv's linear lat/lon (pixel size = sat_map_00's degrees per
                             pixel, origin = the tiles' union top-left corner); RGBA, holes =
                             alpha 0 (alpha is 0 or 255). Tiled 256x256, DEFLATE.
                             Checks: EPSG:4326 geotransform, alpha-band holes, tiled TIFF.
  sample_3857.tif            the mosaic warped (bilinear) to EPSG:3857; RGB with nodata 0
                             (GDAL_NODATA tag "0"; a hole is R=G=B=0, and no valid pixel has
                             any band equal to 0). Stripped (GDAL's default: 1 row/strip), DEFLATE.
                             Checks: projected CRS by EPSG code, nodata holes, strips.
  sample_utm34n_rotated.tif  warped to EPSG:32634 with a geotransform rotated by 12 degrees
                             (non-zero b, d: GDAL writes ModelTransformationTag), 0.27 m pixels;
                             RGBA, holes = alpha 0. Stripped (1 row/strip), DEFLATE.
                             Checks: rotated affine, UTM, pixels outside the area are holes.
  sample_cog.tif             Cloud-Optimised GeoTIFF (GDAL driver COG), EPSG:32634 north-up,
                             0.27 m, RGB + internal per-dataset mask IFD (holes = mask 0),
                             internal overviews 2, 4, 8 (each with its mask), tiles 256x256,
                             DEFLATE. Checks: COG layout, overviews, internal mask.
  sample.mbtiles             GDAL MBTiles driver, zoom 18 only, PNG tiles (GDAL writes an RGB
                             PNG for a fully opaque tile, RGBA where part is transparent, and no
                             row for an empty tile), TMS rows (y counted from the south),
                             metadata bounds/minzoom/maxzoom. Checks: MBTiles reading, TMS flip.
  xyz/18/{x}/{y}.png         XYZ (Google/OSM, y from the north) 256x256 RGBA PNG tiles at zoom
                             18, each rendered by GDAL (bilinear warp of the 4326 mosaic into
                             mercantile.xy_bounds); only tiles with imagery.
                             Checks: XYZ folder reading.
  dem_slope.tif              Float32 DEM, EPSG:32634, 10 m posts, sample area + >=500 m margin,
                             a tilted plane (formula in reference.json), nodata -32768 with one
                             3x3-post void inside the imagery area, a quarter of the way in from
                             its north-west corner. Checks: DEM reading,
                             nodata, interpolation (a plane is reproduced exactly by bilinear).
  N60E022.hgt                SRTM tile (GDAL SRTMHGT driver): 1201x1201 big-endian int16 posts,
                             lat 60..61, lon 22..23, 3 arc-second spacing, heights of a known
                             formula. Checks: .hgt reading (posts at whole arc-seconds).
  nogeoref.tif               bad: a plain RGB TIFF without any geo tag.
  unknown_crs.tif            bad: georeferenced in a user-defined transverse Mercator without
                             any EPSG code (ds.crs.to_epsg() is None). Also has reference points.
  empty.mbtiles              bad: 0 bytes.
  huge_sparse.tif            bad: a valid 60000x60000 px UTM header with no tiles written (a few
                             hundred kB that would decode to 10 GB): refused before decoding.
  mixed_xyz/{17,18}/...      bad: an XYZ folder holding tiles of zoom 17 AND 18.
  reference.json             what the Rust tests compare against: per GeoTIFF size, EPSG, the 6
                             GDAL geotransform coefficients, overviews, hole encoding, TIFF
                             layout, ~16 pixel->lat/lon points (GDAL/PROJ) and hole samples;
                             tile counts/bounds of the MBTiles and XYZ; DEM/HGT formulas, nodata,
                             void and sample heights; map.csv as read; tool versions.

Pixel coordinates in "points" are continuous (GDAL convention: (0,0) is the top-left CORNER of
the first pixel, (width,height) the bottom-right corner of the last). "holes" use integer pixel
indices (the pixel covering [col,col+1) x [row,row+1)); their lat/lon is that pixel's centre.
All GeoTIFFs: pixel-interleaved (PlanarConfiguration 1), no predictor, PixelIsArea, classic TIFF.
Self-checks besides the per-file ones: each sample GeoTIFF, the XYZ and the MBTiles tiles are
compared with the source JPEG pixels at the same lat/lon (map.csv's linear georeferencing); the
mean difference must be well below that of a location 8 JPEG pixels off ("alignment_vs_jpeg").
"""

import csv
import hashlib
import json
import math
import shutil
import sqlite3
import sys
import time
import warnings
from importlib.metadata import version as pkg_version
from pathlib import Path

import mercantile
import numpy as np
import rasterio
import rasterio.shutil
from affine import Affine
from rasterio.crs import CRS
from rasterio.enums import MaskFlags
from rasterio.errors import NotGeoreferencedWarning
from rasterio.io import MemoryFile
from rasterio.transform import from_bounds
from rasterio.warp import Resampling, calculate_default_transform, reproject
from rasterio.warp import transform as warp_transform

REPO = Path(__file__).resolve().parent.parent
MAP_CSV = REPO / "data/sample/map/map.csv"
ZOOM = 18
UTM_RES = 0.27  # metres, rotated and COG fixtures: about the sample tiles' own (0.27 m), so the
#                 comparison with map.csv measures georeferencing, not lost detail
ROTATION_DEG = 12.0
DEM_RES = 10.0
DEM_MARGIN = 500.0
DEM_NODATA = -32768.0
CUSTOM_PROJ4 = "+proj=tmerc +lat_0=60 +lon_0=22.5 +k=0.9999 +x_0=1234 +y_0=0 +ellps=intl +units=m +no_defs"
WGS84 = CRS.from_epsg(4326)
MERC = CRS.from_epsg(3857)
UTM34 = CRS.from_epsg(32634)


def check(cond, msg):
    if not cond:
        raise SystemExit(f"map_fixtures.py: check failed: {msg}")


# ---------------------------------------------------------------------------------- input


def read_map_csv():
    tiles = []
    with open(MAP_CSV, newline="") as f:
        rows = [[c.strip().strip("'\"").strip() for c in r] for r in csv.reader(f, skipinitialspace=True)]
    rows = [r for r in rows if any(r)]
    header = [h.lower() for h in rows[0]]
    check(header[0] == "filename" and len(header) >= 5, f"unexpected map.csv header {rows[0]}")
    for r in rows[1:]:
        name = r[0]
        lat_t, lon_l, lat_b, lon_r = (float(v) for v in r[1:5])
        check(lat_t > lat_b and lon_r > lon_l, f"{name}: corners not north-up")
        with rasterio.open(MAP_CSV.parent / name) as src:
            rgb = src.read()
        check(rgb.shape[0] == 3 and rgb.dtype == np.uint8, f"{name}: not 8-bit RGB")
        tiles.append(dict(filename=name, top_left_lat=lat_t, top_left_lon=lon_l,
                          bottom_right_lat=lat_b, bottom_right_lon=lon_r,
                          width=rgb.shape[2], height=rgb.shape[1], rgb=rgb))
    check(len(tiles) >= 2, "map.csv has fewer than 2 tiles")
    return tiles


def tile_latlon(t, col, row):
    """map.csv's georeferencing: continuous pixel (col,row) of tile t -> (lat, lon), linear."""
    lon = t["top_left_lon"] + (t["bottom_right_lon"] - t["top_left_lon"]) * col / t["width"]
    lat = t["top_left_lat"] + (t["bottom_right_lat"] - t["top_left_lat"]) * row / t["height"]
    return lat, lon


def tile_transform(t):
    return from_bounds(t["top_left_lon"], t["bottom_right_lat"], t["bottom_right_lon"],
                       t["top_left_lat"], t["width"], t["height"])


# ----------------------------------------------------------------------------- helpers


def warp_rgba(src, src_transform, src_crs, dst_shape, dst_transform, dst_crs):
    """GDAL bilinear warp of an RGBA uint8 array (band 4 = alpha) into a new grid."""
    dst = np.zeros((4,) + dst_shape, np.uint8)
    reproject(src, dst, src_transform=src_transform, src_crs=src_crs, dst_transform=dst_transform,
              dst_crs=dst_crs, src_alpha=4, dst_alpha=4, resampling=Resampling.bilinear,
              num_threads=1, init_dest_nodata=True)
    return dst


def binary_alpha(rgba):
    """Alpha 0 or 255 (GDAL's bilinear alpha is fractional on the imagery's edge); RGB 0 in holes."""
    out = rgba.copy()
    valid = rgba[3] >= 128
    out[3] = np.where(valid, 255, 0)
    out[:3, ~valid] = 0
    return out


def write_gtiff(path, data, crs, transform, **opts):
    profile = dict(driver="GTiff", width=data.shape[2], height=data.shape[1], count=data.shape[0],
                   dtype=data.dtype, compress="DEFLATE")
    if crs is not None:
        profile.update(crs=crs, transform=transform)
    profile.update(opts)
    with rasterio.open(path, "w", **profile) as dst:
        dst.write(data)


def mem_dataset(memfile, data, crs, transform, mask=None, **opts):
    ds = memfile.open(driver="GTiff", width=data.shape[2], height=data.shape[1], count=data.shape[0],
                      dtype=data.dtype, crs=crs, transform=transform, **opts)
    ds.write(data)
    if mask is not None:
        ds.write_mask(mask)
    return ds


def to_latlon(crs, xs, ys):
    lons, lats = warp_transform(crs, WGS84, list(xs), list(ys))
    return lats, lons


def from_latlon(crs, lats, lons):
    return warp_transform(WGS84, crs, list(lons), list(lats))


def geotransform(t):
    return [t.c, t.a, t.b, t.f, t.d, t.e]  # GDAL order: x0, dx/dcol, dx/drow, y0, dy/dcol, dy/drow


TIFF_TYPES = {1: "B", 2: "s", 3: "H", 4: "I", 5: "II", 6: "b", 7: "B", 8: "h", 9: "i", 10: "ii",
              11: "f", 12: "d", 16: "Q", 17: "q", 18: "Q"}


def read_tiff_tags(path):
    """Every IFD of a classic or Big TIFF as {tag: tuple of values} (only to describe what GDAL wrote)."""
    import struct
    b = path.read_bytes()
    bo = {b"II": "<", b"MM": ">"}[b[:2]]
    magic = struct.unpack(bo + "H", b[2:4])[0]
    big = magic == 43
    off = struct.unpack(bo + ("Q" if big else "I"), b[8:16] if big else b[4:8])[0]
    ifds = []
    while off:
        n = struct.unpack(bo + ("Q" if big else "H"), b[off:off + (8 if big else 2)])[0]
        p = off + (8 if big else 2)
        tags = {}
        for _ in range(n):
            if big:
                tag, typ, cnt = struct.unpack(bo + "HHQ", b[p:p + 12])
                val, vsize = b[p + 12:p + 20], 8
            else:
                tag, typ, cnt = struct.unpack(bo + "HHI", b[p:p + 8])
                val, vsize = b[p + 8:p + 12], 4
            fmt = TIFF_TYPES[typ]
            size = struct.calcsize(bo + fmt) * cnt
            if size > vsize:
                o = struct.unpack(bo + ("Q" if big else "I"), val)[0]
                val = b[o:o + size]
            if typ == 2:
                tags[tag] = (val[:cnt].rstrip(b"\0").decode("latin-1"),)
            else:
                tags[tag] = struct.unpack(bo + fmt * cnt, val[:size])
            p += 20 if big else 12
        ifds.append(tags)
        off = struct.unpack(bo + ("Q" if big else "I"), b[p:p + (8 if big else 4)])[0]
    return big, ifds


GEO_TAGS = {33550: "ModelPixelScale", 33922: "ModelTiepoint", 34264: "ModelTransformation",
            34735: "GeoKeyDirectory", 34736: "GeoDoubleParams", 34737: "GeoAsciiParams",
            42112: "GDAL_METADATA", 42113: "GDAL_NODATA"}
GEO_KEYS = {1024: "GTModelType", 1025: "GTRasterType", 2048: "GeographicType", 3072: "ProjectedCSType"}


def tiff_ifds(path):
    """TIFF layout per IFD: size, subfile type, compression, photometric, tiles/strips, geo tags."""
    comp = {1: "none", 5: "lzw", 7: "jpeg", 8: "deflate", 32946: "deflate", 50000: "zstd"}
    phot = {0: "min-is-white", 1: "min-is-black", 2: "rgb", 3: "palette", 4: "mask", 6: "ycbcr"}
    big, ifds = read_tiff_tags(path)
    out = []
    for i, tg in enumerate(ifds):
        g = lambda k, d=None: tg[k][0] if k in tg else d
        ifd = dict(width=g(256), height=g(257), new_subfile_type=g(254, 0), bits_per_sample=list(tg.get(258, ())),
                   samples_per_pixel=g(277, 1), compression=comp.get(g(259, 1), g(259)),
                   photometric=phot.get(g(262), g(262)), planar_config=g(284, 1), predictor=g(317, 1),
                   sample_format=list(tg.get(339, (1,))), extra_samples=list(tg.get(338, ())),
                   layout="tiles" if 322 in tg else "strips")
        if 322 in tg:
            ifd["tile_size"] = [g(322), g(323)]
        else:
            ifd["rows_per_strip"] = g(278)
        geo = {GEO_TAGS[k]: (list(v) if k != 42112 else "<xml>") for k, v in tg.items() if k in GEO_TAGS}
        if "GeoKeyDirectory" in geo:
            keys = geo["GeoKeyDirectory"]
            geo["GeoKeyDirectory"] = {GEO_KEYS.get(keys[j], keys[j]): keys[j + 3]
                                      for j in range(4, len(keys), 4) if keys[j + 1] == 0}
        if geo:
            ifd["geo"] = geo
        out.append(ifd)
    return dict(bigtiff=big, ifds=out)


def sample_points(ds):
    """4 outer corners + a 4x3 grid of interior points with non-integer pixel coordinates."""
    w, h = ds.width, ds.height
    pts = [(0.0, 0.0), (float(w), 0.0), (0.0, float(h)), (float(w), float(h))]
    for fy, dy in ((0.2, 0.75), (0.5, 0.5), (0.8, 0.125)):
        for fx, dx in ((0.1, 0.25), (0.4, 0.5), (0.6, 0.75), (0.9, 0.375)):
            pts.append((math.floor(w * fx) + dx, math.floor(h * fy) + dy))
    xs, ys = zip(*(ds.transform * p for p in pts))
    lats, lons = to_latlon(ds.crs, xs, ys)
    return [dict(col=c, row=r, x=x, y=y, lat=la, lon=lo)
            for (c, r), x, y, la, lo in zip(pts, xs, ys, lats, lons)]


def latlon_to_pixel(ds, lat, lon):
    xs, ys = from_latlon(ds.crs, [lat], [lon])
    return ~ds.transform * (xs[0], ys[0])


def hole_samples(ds, probes):
    """probes: [(label, lat, lon, expect_hole or None)] -> hole status from GDAL's dataset mask."""
    mask = ds.dataset_mask()
    out = []
    for label, lat, lon, expect in probes:
        c, r = latlon_to_pixel(ds, lat, lon)
        col, row = int(math.floor(c)), int(math.floor(r))
        check(0 <= col < ds.width and 0 <= row < ds.height, f"{ds.name}: probe {label} off raster")
        hole = bool(mask[row, col] == 0)
        if expect is not None:
            check(hole == expect, f"{ds.name}: probe {label} hole={hole}, expected {expect}")
        xs, ys = ds.transform * (col + 0.5, row + 0.5)
        la, lo = to_latlon(ds.crs, [xs], [ys])
        out.append(dict(label=label, col=col, row=row, lat=la[0], lon=lo[0], hole=hole))
    return out


def describe_geotiff(path, hole_encoding, probes):
    with rasterio.open(path) as ds:
        d = dict(file=path.name, driver=ds.driver, width=ds.width, height=ds.height,
                 bands=ds.count, dtype=ds.dtypes[0], crs=ds.crs.to_epsg() if ds.crs else None,
                 transform=geotransform(ds.transform), overviews=ds.overviews(1),
                 colorinterp=[c.name for c in ds.colorinterp], nodata=ds.nodata,
                 mask_flags=[[f.name for f in fl] for fl in ds.mask_flag_enums],
                 area_or_point=ds.tags().get("AREA_OR_POINT"), hole_encoding=hole_encoding,
                 compression=ds.compression.name if ds.compression else None,
                 block_shape=list(ds.block_shapes[0]))
        if d["crs"] is None:
            d["crs_proj4"] = ds.crs.to_proj4()
            d["crs_wkt"] = ds.crs.to_wkt()
        d["points"] = sample_points(ds)
        d["holes"] = hole_samples(ds, probes) if probes else []
    d["tiff_ifds"] = tiff_ifds(path)
    return d


def raster_lookup(ds):
    """(lat, lon) -> RGB of the pixel of ds covering it, None off the raster or in a hole."""
    data, mask = ds.read(), ds.dataset_mask()

    def lookup(lat, lon):
        c, r = latlon_to_pixel(ds, lat, lon)
        col, row = int(math.floor(c)), int(math.floor(r))
        if not (0 <= col < ds.width and 0 <= row < ds.height) or mask[row, col] == 0:
            return None
        return data[:3, row, col].astype(np.float64)

    return lookup


def alignment_check(name, tiles, lookup):
    """Compares the source JPEG pixels with the fixture at the same lat/lon (per map.csv): the
    mean absolute difference must be well below that at a location 8 source pixels off."""
    diffs, shifted = [], []
    for t in tiles:
        for i in range(6, 60):  # fixed lattice of interior JPEG pixels, away from tile edges
            col = 20 + (i * 97) % (t["width"] - 40)
            row = 20 + (i * 61) % (t["height"] - 40)
            ref = t["rgb"][:, row, col].astype(np.float64)
            for dc, out in ((0.0, diffs), (8.0, shifted)):
                lat, lon = tile_latlon(t, col + 0.5 + dc, row + 0.5 + dc)
                v = lookup(lat, lon)
                if v is not None:
                    out.append(np.abs(v - ref).mean())
    check(len(diffs) > 100, f"{name}: too few alignment samples")
    a, s = float(np.mean(diffs)), float(np.mean(shifted))
    check(a < 0.7 * s and a < 25, f"{name}: imagery misaligned (MAD {a:.1f} vs {s:.1f} when 8 px off)")
    return dict(mad_aligned=round(a, 2), mad_8px_off=round(s, 2))


# --------------------------------------------------------------------------------- main


def main():
    if len(sys.argv) != 2:
        raise SystemExit("usage: map_fixtures.py OUT_DIR")
    out = Path(sys.argv[1]).resolve()
    out.mkdir(parents=True, exist_ok=True)
    for sub in ("xyz", "mixed_xyz"):
        if (out / sub).exists():
            shutil.rmtree(out / sub)
    t_start = time.monotonic()
    warnings.simplefilter("ignore", NotGeoreferencedWarning)
    ref = dict(
        versions=dict(rasterio=rasterio.__version__, gdal=rasterio.__gdal_version__,
                      proj=rasterio.__proj_version__, mercantile=pkg_version("mercantile"),
                      affine=pkg_version("affine"), numpy=np.__version__),
        conventions=dict(
            points="continuous pixel coords, (0,0) = top-left corner of the first pixel; "
                   "x,y = transform*(col,row) in the file's CRS; lat/lon by PROJ (EPSG:4326)",
            transform="GDAL geotransform [x0, dx/dcol, dx/drow, y0, dy/dcol, dy/drow]",
            holes="integer pixel index (col,row); lat/lon of that pixel's centre; hole from GDAL's dataset mask",
        ),
    )

    tiles = read_map_csv()
    ref["map_csv"] = [{k: v for k, v in t.items() if k != "rgb"} for t in tiles]

    # ---- sample_4326.tif: mosaic on map.csv's own linear lat/lon grid
    t0 = tiles[0]
    dx = (t0["bottom_right_lon"] - t0["top_left_lon"]) / t0["width"]
    dy = (t0["top_left_lat"] - t0["bottom_right_lat"]) / t0["height"]
    west = min(t["top_left_lon"] for t in tiles)
    north = max(t["top_left_lat"] for t in tiles)
    east = max(t["bottom_right_lon"] for t in tiles)
    south = min(t["bottom_right_lat"] for t in tiles)
    w = math.ceil((east - west) / dx - 1e-9)
    h = math.ceil((north - south) / dy - 1e-9)
    mosaic_tf = Affine(dx, 0.0, west, 0.0, -dy, north)
    mosaic = np.zeros((4, h, w), np.uint8)
    for t in tiles:  # map.csv order; a later tile wins in the (sub-pixel) overlaps
        src = np.concatenate([t["rgb"], np.full((1, t["height"], t["width"]), 255, np.uint8)])
        warped = warp_rgba(src, tile_transform(t), WGS84, (h, w), mosaic_tf, WGS84)
        cover = warped[3] >= 128
        mosaic[:3, cover] = warped[:3, cover]
        mosaic[3, cover] = 255
    write_gtiff(out / "sample_4326.tif", mosaic, WGS84, mosaic_tf, tiled=True, blockxsize=256,
                blockysize=256, photometric="RGB", ALPHA="YES")
    ref["area_bounds_lonlat"] = dict(west=west, south=south, east=east, north=north)
    ref["mosaic_grid"] = dict(origin="(west, north) of the tiles' union", deg_per_px_lon=dx,
                              deg_per_px_lat=dy, from_tile=t0["filename"])

    # Probes for holes: each tile's centre (imagery), the middle of the missing south-east
    # quadrant (hole), and for the warped files also a point outside the area (hole).
    probes = [(f"centre of {t['filename']}",) + tile_latlon(t, t["width"] / 2, t["height"] / 2) + (False,)
              for t in tiles]
    quad = [t for t in tiles if t["filename"] == "sat_map_03.jpg"]
    col5 = [t for t in tiles if t["filename"] == "sat_map_05.jpg"]
    if quad and col5:
        probes.append(("missing tile 04 (south of sat_map_05, east of sat_map_03)",
                       (quad[0]["top_left_lat"] + quad[0]["bottom_right_lat"]) / 2,
                       (col5[0]["top_left_lon"] + col5[0]["bottom_right_lon"]) / 2, True))

    # ---- sample_3857.tif: GDAL bilinear warp to Web Mercator, RGB + nodata 0
    m_tf, mw, mh = calculate_default_transform(WGS84, MERC, w, h, west, north - h * dy, west + w * dx, north)
    merc_rgba = binary_alpha(warp_rgba(mosaic, mosaic_tf, WGS84, (mh, mw), m_tf, MERC))
    valid = merc_rgba[3] == 255
    merc_rgb = merc_rgba[:3].copy()
    merc_rgb[:, valid] = np.maximum(merc_rgb[:, valid], 1)  # no valid pixel has a 0 band
    write_gtiff(out / "sample_3857.tif", merc_rgb, MERC, m_tf, nodata=0, photometric="RGB")
    with rasterio.open(out / "sample_3857.tif") as ds:
        back, msk = ds.read(), ds.dataset_mask()
        check(np.array_equal(msk == 0, (back == 0).all(axis=0)) and np.array_equal(msk == 0, (back == 0).any(axis=0)),
              "sample_3857.tif: holes are not exactly the R=G=B=0 pixels")
        check(0.05 < (msk == 0).mean() < 0.5, "sample_3857.tif: implausible hole fraction")

    # ---- sample_utm34n_rotated.tif: UTM 34N, grid rotated by 12 degrees
    edge_lat = np.concatenate([np.linspace(north, south, 9), np.full(9, south), np.linspace(south, north, 9), np.full(9, north)])
    edge_lon = np.concatenate([np.full(9, west), np.linspace(west, east, 9), np.full(9, east), np.linspace(east, west, 9)])
    ue, un = from_latlon(UTM34, edge_lat, edge_lon)
    lin = Affine.rotation(ROTATION_DEG) * Affine.scale(UTM_RES, -UTM_RES)
    gc, gr = zip(*((~lin) * p for p in zip(ue, un)))
    c0, r0 = math.floor(min(gc)) - 4, math.floor(min(gr)) - 4
    rw, rh = math.ceil(max(gc)) + 4 - c0, math.ceil(max(gr)) + 4 - r0
    ox, oy = lin * (c0, r0)
    rot_tf = Affine.translation(ox, oy) * lin
    check(abs(rot_tf.b) > 1e-3 and abs(rot_tf.d) > 1e-3, "rotated transform has no rotation terms")
    rot = binary_alpha(warp_rgba(mosaic, mosaic_tf, WGS84, (rh, rw), rot_tf, UTM34))
    write_gtiff(out / "sample_utm34n_rotated.tif", rot, UTM34, rot_tf, photometric="RGB", ALPHA="YES")
    with rasterio.open(out / "sample_utm34n_rotated.tif") as ds:
        check(ds.transform.b != 0 and ds.transform.d != 0, "rotation lost in the written file")
        check(ds.crs.to_epsg() == 32634, "rotated file is not EPSG:32634")

    # ---- sample_cog.tif: COG, UTM 34N north-up, RGB + internal mask, overviews
    ux0 = math.floor(min(ue) / UTM_RES) * UTM_RES - 2
    uy1 = math.ceil(max(un) / UTM_RES) * UTM_RES + 2
    cw = math.ceil((max(ue) + 2 - ux0) / UTM_RES)
    chh = math.ceil((uy1 - (min(un) - 2)) / UTM_RES)
    cog_tf = Affine(UTM_RES, 0.0, ux0, 0.0, -UTM_RES, uy1)
    cog = binary_alpha(warp_rgba(mosaic, mosaic_tf, WGS84, (chh, cw), cog_tf, UTM34))
    with MemoryFile() as mf:
        with mem_dataset(mf, cog[:3], UTM34, cog_tf, mask=cog[3], photometric="RGB") as src:
            rasterio.shutil.copy(src, out / "sample_cog.tif", driver="COG", compress="DEFLATE",
                                 blocksize=256, overview_resampling="average", num_threads=1)
    with rasterio.open(out / "sample_cog.tif") as ds:
        ovr = ds.overviews(1)
        check(2 in ovr and 4 in ovr, f"COG overviews {ovr}")
        check(ds.tags(ns="IMAGE_STRUCTURE").get("LAYOUT") == "COG", "sample_cog.tif is not LAYOUT=COG")
        check(all(MaskFlags.per_dataset in f for f in ds.mask_flag_enums), "COG has no per-dataset mask")

    # ---- unknown_crs.tif: user-defined tmerc, no EPSG code
    custom = CRS.from_proj4(CUSTOM_PROJ4)
    kx, ky = from_latlon(custom, edge_lat, edge_lon)
    k_tf = Affine(2.0, 0.0, math.floor(min(kx)), 0.0, -2.0, math.ceil(max(ky)))
    kw, kh = math.ceil((max(kx) - k_tf.c) / 2.0), math.ceil((k_tf.f - min(ky)) / 2.0)
    unk = binary_alpha(warp_rgba(mosaic, mosaic_tf, WGS84, (kh, kw), k_tf, custom))
    write_gtiff(out / "unknown_crs.tif", unk[:3], custom, k_tf, photometric="RGB")
    with rasterio.open(out / "unknown_crs.tif") as ds:
        check(ds.crs is not None and ds.crs.to_epsg() is None, f"unknown_crs.tif got EPSG {ds.crs.to_epsg()}")

    # ---- nogeoref.tif: plain RGB TIFF, no geo tags at all
    write_gtiff(out / "nogeoref.tif", np.ascontiguousarray(t0["rgb"][:, :64, :96]), None, None,
                compress="NONE", photometric="RGB")
    with rasterio.open(out / "nogeoref.tif") as ds:
        check(ds.crs is None and ds.transform.is_identity, "nogeoref.tif is georeferenced")

    # ---- empty.mbtiles
    (out / "empty.mbtiles").write_bytes(b"")

    # ---- huge_sparse.tif: a valid 60000 x 60000 px header (3 km at 5 cm) with no tiles written
    # (GDAL's SPARSE_OK): a few hundred kB that would decode to 10 GB
    with rasterio.open(out / "huge_sparse.tif", "w", driver="GTiff", width=60000, height=60000,
                       count=3, dtype="uint8", crs="EPSG:32634",
                       transform=Affine(0.05, 0.0, 580000.0, 0.0, -0.05, 6697000.0),
                       tiled=True, compress="DEFLATE", SPARSE_OK=True):
        pass

    # ---- GeoTIFF reference entries (+ imagery alignment self-checks)
    ref["geotiffs"] = {}
    encodings = {
        "sample_4326.tif": "alpha band 4 (ExtraSamples=2 unassociated alpha): 0 = hole, 255 = imagery",
        "sample_3857.tif": "nodata 0 (GDAL_NODATA tag 42113 = \"0\"): hole iff R=G=B=0; valid pixels have every band >= 1",
        "sample_utm34n_rotated.tif": "alpha band 4 (ExtraSamples=2 unassociated alpha): 0 = hole, 255 = imagery",
        "sample_cog.tif": "internal per-dataset mask: an extra IFD per resolution with NewSubfileType bit 4 (mask), "
                          "1 bit/pixel, Photometric=4 (transparency mask), DEFLATE; 0 = hole, 1 (GDAL reads 255) = imagery",
        "unknown_crs.tif": "none (RGB, outside the area is black)",
    }
    for name in ("sample_4326.tif", "sample_3857.tif", "sample_utm34n_rotated.tif", "sample_cog.tif", "unknown_crs.tif"):
        pr = None if name == "unknown_crs.tif" else list(probes)
        if name in ("sample_utm34n_rotated.tif",) and pr is not None:
            with rasterio.open(out / name) as ds:
                lat, lon = to_latlon(ds.crs, *zip(ds.transform * (1.5, 1.5)))
            pr.append(("outside the area (near pixel 1,1)", lat[0], lon[0], True))
        d = describe_geotiff(out / name, encodings[name], pr)
        if name != "unknown_crs.tif":  # its 2 m pixels are too coarse for this check
            with rasterio.open(out / name) as ds:
                d["alignment_vs_jpeg"] = alignment_check(name, tiles, raster_lookup(ds))
        ref["geotiffs"][name] = d

    # same geographic point (centre of sat_map_00) through each file's own transform
    clat, clon = tile_latlon(t0, t0["width"] / 2, t0["height"] / 2)
    cross = {}
    for name in ("sample_4326.tif", "sample_3857.tif", "sample_utm34n_rotated.tif", "sample_cog.tif"):
        with rasterio.open(out / name) as ds:
            c, r = latlon_to_pixel(ds, clat, clon)
            x, y = ds.transform * (c, r)
            la, lo = to_latlon(ds.crs, [x], [y])
            err = math.hypot((la[0] - clat) * 111_320, (lo[0] - clon) * 111_320 * math.cos(math.radians(clat)))
            check(err < 0.01, f"{name}: round trip of sat_map_00's centre is {err} m off")
            cross[name] = dict(col=c, row=r)
    ref["sat_map_00_centre"] = dict(lat=clat, lon=clon, pixel_in=cross)

    # ---- xyz/18/{x}/{y}.png: XYZ tiles rendered by GDAL from the 4326 mosaic
    xyz_tiles = []
    for tile in sorted(mercantile.tiles(west, south, east, north, ZOOM), key=lambda q: (q.x, q.y)):
        xb = mercantile.xy_bounds(tile)
        tf = from_bounds(xb.left, xb.bottom, xb.right, xb.top, 256, 256)
        rgba = warp_rgba(mosaic, mosaic_tf, WGS84, (256, 256), tf, MERC)
        if not rgba[3].any():
            continue
        write_png(out / "xyz" / str(ZOOM) / str(tile.x) / f"{tile.y}.png", rgba)
        xyz_tiles.append((tile, rgba))
    check(len(xyz_tiles) >= 4, "too few XYZ tiles")
    ref["xyz"] = tile_set_entry([q for q, _ in xyz_tiles], "xyz/{z}/{x}/{y}.png, y from the north (XYZ/Google)")

    def xyz_lookup(lat, lon):
        q = mercantile.tile(lon, lat, ZOOM)
        hit = [a for t, a in xyz_tiles if t == q]
        if not hit:
            return None
        xb = mercantile.xy_bounds(q)
        mx, my = mercantile.xy(lon, lat)
        col = int((mx - xb.left) / (xb.right - xb.left) * 256)
        row = int((xb.top - my) / (xb.top - xb.bottom) * 256)
        a = hit[0]
        return a[:3, row, col].astype(np.float64) if a[3, row, col] == 255 else None

    ref["xyz"]["alignment_vs_jpeg"] = alignment_check("xyz", tiles, xyz_lookup)

    # ---- mixed_xyz: two zoom-18 tiles and their zoom-17 parent
    for q, a in xyz_tiles[:2]:
        write_png(out / "mixed_xyz" / str(ZOOM) / str(q.x) / f"{q.y}.png", a)
    par = mercantile.parent(xyz_tiles[0][0])
    xb = mercantile.xy_bounds(par)
    write_png(out / "mixed_xyz" / str(par.z) / str(par.x) / f"{par.y}.png",
              warp_rgba(mosaic, mosaic_tf, WGS84, (256, 256), from_bounds(xb.left, xb.bottom, xb.right, xb.top, 256, 256), MERC))
    ref["mixed_xyz"] = dict(zooms=[par.z, ZOOM], tiles=[[q.z, q.x, q.y] for q, _ in xyz_tiles[:2]] + [[par.z, par.x, par.y]])

    # ---- sample.mbtiles: GDAL MBTiles driver from an RGBA EPSG:3857 dataset (same grid as sample_3857)
    mb = out / "sample.mbtiles"
    if mb.exists():
        mb.unlink()
    with MemoryFile() as mf:
        with mem_dataset(mf, merc_rgba, MERC, m_tf, photometric="RGB", ALPHA="YES") as src:
            rasterio.shutil.copy(src, mb, driver="MBTiles", TILE_FORMAT="PNG", RESAMPLING="BILINEAR",
                                 ZOOM_LEVEL_STRATEGY="LOWER")
    ref["mbtiles"] = mbtiles_entry(mb, tiles)

    # ---- dem_slope.tif: tilted plane in UTM 34N, 10 m posts
    e0, n0 = float(round(min(ue))), float(round(min(un)))
    dx0 = math.floor((min(ue) - DEM_MARGIN) / DEM_RES) * DEM_RES
    dy1 = math.ceil((max(un) + DEM_MARGIN) / DEM_RES) * DEM_RES
    dw = math.ceil((max(ue) + DEM_MARGIN - dx0) / DEM_RES)
    dh = math.ceil((dy1 - (min(un) - DEM_MARGIN)) / DEM_RES)
    dem_tf = Affine(DEM_RES, 0.0, dx0, 0.0, -DEM_RES, dy1)
    cols, rows = np.meshgrid(np.arange(dw), np.arange(dh))
    pe = dx0 + (cols + 0.5) * DEM_RES
    pn = dy1 - (rows + 0.5) * DEM_RES
    dem = (40.0 + 0.08 * (pe - e0) + 0.03 * (pn - n0)).astype(np.float32)
    # void: 3x3 posts centred a quarter of the way into the imagery area from its north-west corner
    vc = int((min(ue) + 0.25 * (max(ue) - min(ue)) - dx0) // DEM_RES)
    vr = int((dy1 - (max(un) - 0.25 * (max(un) - min(un)))) // DEM_RES)
    dem[vr - 1:vr + 2, vc - 1:vc + 2] = DEM_NODATA
    write_gtiff(out / "dem_slope.tif", dem[None], UTM34, dem_tf, nodata=DEM_NODATA)
    ref["dem_slope"] = dem_entry(out / "dem_slope.tif", e0, n0, vr, vc)

    # ---- N60E022.hgt: SRTM 3 arc-second tile
    rr, cc = np.meshgrid(np.arange(1201), np.arange(1201), indexing="ij")
    hgt = np.floor_divide(2640 - 2 * rr + cc + 12, 24).astype(np.int16)  # = floor(10+100(lat-60)+50(lon-22)+0.5)
    h_tf = Affine(1 / 1200, 0.0, 22 - 0.5 / 1200, 0.0, -1 / 1200, 61 + 0.5 / 1200)
    with MemoryFile() as mf:
        with mem_dataset(mf, hgt[None], WGS84, h_tf) as src:
            rasterio.shutil.copy(src, out / "N60E022.hgt", driver="SRTMHGT")
    ref["srtm_hgt"] = hgt_entry(out / "N60E022.hgt", hgt)

    leftovers = [p.name for p in out.rglob("*.aux.xml")]
    check(not leftovers, f"GDAL left sidecar files {leftovers}")
    ref["files"] = {str(p.relative_to(out)): dict(bytes=p.stat().st_size, sha256=sha256(p))
                    for p in sorted(out.rglob("*")) if p.is_file() and p.name != "reference.json"}
    (out / "reference.json").write_text(json.dumps(ref, indent=1, sort_keys=False) + "\n")
    total = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    print(f"map fixtures in {out}: {len(ref['files']) + 1} files, {total / 1e6:.1f} MB, "
          f"{time.monotonic() - t_start:.1f} s (GDAL {rasterio.__gdal_version__})")


def sha256(p):
    return hashlib.sha256(p.read_bytes()).hexdigest()


def write_png(path, rgba):
    path.parent.mkdir(parents=True, exist_ok=True)
    with rasterio.open(path, "w", driver="PNG", width=rgba.shape[2], height=rgba.shape[1], count=4,
                       dtype="uint8") as dst:
        dst.write(rgba)


def tile_set_entry(tile_list, scheme):
    b = [mercantile.bounds(q) for q in tile_list]
    return dict(scheme=scheme, zoom=ZOOM, tile_count=len(tile_list), tile_size=256,
                x_range=[min(q.x for q in tile_list), max(q.x for q in tile_list)],
                y_range_xyz=[min(q.y for q in tile_list), max(q.y for q in tile_list)],
                union_bounds_lonlat=dict(west=min(v.west for v in b), south=min(v.south for v in b),
                                         east=max(v.east for v in b), north=max(v.north for v in b)),
                tiles=[[q.x, q.y] for q in tile_list])


def mbtiles_entry(path, tiles):
    con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    try:
        meta = dict(con.execute("SELECT name, value FROM metadata").fetchall())
        rows = con.execute("SELECT zoom_level, tile_column, tile_row, tile_data FROM tiles "
                           "ORDER BY zoom_level, tile_column, tile_row").fetchall()
    finally:
        con.close()
    zooms = sorted({r[0] for r in rows})
    check(zooms == [ZOOM], f"MBTiles zooms {zooms}, wanted [{ZOOM}]")
    check(meta.get("minzoom") == str(ZOOM) and meta.get("maxzoom") == str(ZOOM), f"MBTiles metadata {meta}")
    check(meta.get("format") == "png", f"MBTiles format {meta.get('format')}")
    qs, modes, decoded = [], set(), {}
    for z, x, tms_y, blob in rows:
        q = mercantile.Tile(x, (1 << z) - 1 - tms_y, z)  # TMS row -> XYZ y
        qs.append(q)
        with MemoryFile(blob) as mf, mf.open() as t:  # decoded by GDAL's PNG driver
            check(t.driver == "PNG" and (t.width, t.height) == (256, 256), f"MBTiles tile {q} not a 256x256 PNG")
            a = t.read()
        modes.add({3: "RGB", 4: "RGBA"}.get(a.shape[0], str(a.shape[0])))
        decoded[q] = a if a.shape[0] == 4 else np.concatenate([a, np.full((1, 256, 256), 255, np.uint8)])
    d = tile_set_entry(qs, "MBTiles: tiles(zoom_level, tile_column, tile_row) with TMS rows: "
                           "tile_row = 2^zoom - 1 - y_xyz; tiles, x_range, y_range_xyz are given as XYZ")
    d["tile_rows_tms"] = sorted({(1 << ZOOM) - 1 - q.y for q in qs})
    d["metadata"] = meta
    d["png_modes"] = sorted(modes)

    def lookup(lat, lon):
        q = mercantile.tile(lon, lat, ZOOM)
        if q not in decoded:
            return None
        xb = mercantile.xy_bounds(q)
        mx, my = mercantile.xy(lon, lat)
        col = int((mx - xb.left) / (xb.right - xb.left) * 256)
        row = int((xb.top - my) / (xb.top - xb.bottom) * 256)
        a = decoded[q]
        return a[:3, row, col].astype(np.float64) if a[3, row, col] == 255 else None

    d["alignment_vs_jpeg"] = alignment_check("mbtiles", tiles, lookup)
    return d


def dem_entry(path, e0, n0, vr, vc):
    with rasterio.open(path) as ds:
        z = ds.read(1)
        tf = ds.transform
        check(ds.nodata == DEM_NODATA and ds.crs.to_epsg() == 32634, "DEM nodata/CRS")
        pts = []
        for fr, fc in ((0.1, 0.1), (0.1, 0.9), (0.5, 0.5), (0.9, 0.1), (0.9, 0.9), (0.3, 0.7),
                       (0.7, 0.3), (0.5, 0.05), (0.05, 0.5), (0.62, 0.41)):
            r, c = int(ds.height * fr), int(ds.width * fc)
            x, y = tf * (c + 0.5, r + 0.5)
            la, lo = to_latlon(ds.crs, [x], [y])
            hf = 40.0 + 0.08 * (x - e0) + 0.03 * (y - n0)
            check(abs(float(z[r, c]) - hf) < 1e-3, "DEM post value vs formula")
            pts.append(dict(col=c, row=r, e=x, n=y, lat=la[0], lon=lo[0], height=float(z[r, c]), height_formula=hf))
        void_posts = []
        for r in range(vr - 1, vr + 2):
            for c in range(vc - 1, vc + 2):
                check(z[r, c] == DEM_NODATA, "void post not nodata")
                x, y = tf * (c + 0.5, r + 0.5)
                la, lo = to_latlon(ds.crs, [x], [y])
                void_posts.append(dict(col=c, row=r, lat=la[0], lon=lo[0]))
        vx, vy = tf * (vc + 0.5, vr + 0.5)
        vla, vlo = to_latlon(ds.crs, [vx], [vy])
        (w_, s_), (e_, n_) = (tf * (0, ds.height)), (tf * (ds.width, 0))
        bla, blo = to_latlon(ds.crs, [w_, e_, w_, e_], [s_, s_, n_, n_])
        return dict(
            file=path.name, crs=32634, width=ds.width, height=ds.height, dtype=ds.dtypes[0],
            transform=geotransform(tf), nodata=DEM_NODATA, area_or_point=ds.tags().get("AREA_OR_POINT"),
            post_spacing_m=DEM_RES, hole_encoding="nodata -32768 (GDAL_NODATA tag 42113)",
            formula="height = 40 + 0.08*(E - E0) + 0.03*(N - N0), E/N in EPSG:32634 metres; "
                    "E0/N0 = the sample area's west/south edge (min UTM easting/northing of its "
                    "outline) rounded to the metre; post (col,row) holds the value at its pixel "
                    "centre E = x0 + (col+0.5)*10, N = y0 - (row+0.5)*10 (PixelIsArea)",
            E0=e0, N0=n0,
            interpolation_note="the surface is a plane, so bilinear interpolation between post "
                               "centres gives the formula exactly (up to Float32) anywhere at least "
                               "one post away from the void and the outer half-post border",
            void=dict(centre_col=vc, centre_row=vr, size_posts=[3, 3], centre_lat=vla[0], centre_lon=vlo[0],
                      posts=void_posts),
            bounds_lonlat_of_corners=dict(sw=[blo[0], bla[0]], se=[blo[1], bla[1]], nw=[blo[2], bla[2]], ne=[blo[3], bla[3]]),
            points=pts, tiff_ifds=tiff_ifds(path))


def hgt_entry(path, hgt):
    with rasterio.open(path) as ds:
        check(ds.driver == "SRTMHGT" and (ds.width, ds.height) == (1201, 1201), "HGT size/driver")
        z = ds.read(1)
        check(np.array_equal(z, hgt), "HGT read back differs")
        tf = ds.transform
        pts = []
        for r, c in ((0, 0), (0, 1200), (1200, 0), (1200, 1200), (600, 600), (6, 0), (123, 456),
                     (1000, 77), (481, 1111), (300, 900)):
            lat, lon = 61 - r / 1200, 22 + c / 1200
            x, y = tf * (c + 0.5, r + 0.5)
            check(abs(x - lon) < 1e-9 and abs(y - lat) < 1e-9, "HGT post position")
            pts.append(dict(col=c, row=r, lat=lat, lon=lon, height=int(z[r, c])))
        file_bytes = path.read_bytes()
        check(len(file_bytes) == 1201 * 1201 * 2, "HGT size")
        be = np.frombuffer(file_bytes, ">i2").reshape(1201, 1201)
        check(np.array_equal(be, hgt), "HGT is not big-endian row-major from the north")
        return dict(
            file=path.name, driver=ds.driver, width=1201, height=1201, dtype=ds.dtypes[0], crs=ds.crs.to_epsg(),
            transform=geotransform(tf), nodata=ds.nodata, area_or_point=ds.tags().get("AREA_OR_POINT"),
            layout="1201x1201 big-endian int16, row 0 = lat 61 (north), col 0 = lon 22; post "
                   "(col,row) is AT lat 61 - row/1200, lon 22 + col/1200 (GDAL's transform puts the "
                   "pixel centre there: origin half a post NW of 61N 22E)",
            formula="height = floor(10 + 100*(lat - 60) + 50*(lon - 22) + 0.5) metres at each post "
                    "(evaluated exactly: floor((2640 - 2*row + col + 12) / 24))",
            points=pts)


if __name__ == "__main__":
    with rasterio.Env(GDAL_PAM_ENABLED="NO", GDAL_NUM_THREADS="1", CPL_DEBUG="OFF"):
        main()
