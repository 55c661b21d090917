//! A minimal JPEG marker walker: finds the frame header (SOF) and reads the
//! image dimensions without decoding anything, so a decompression bomb (a
//! small file claiming a huge image) is refused before any decoder sees it.
//!
//! It walks the marker segments from SOI up to the first SOF and stops; the
//! entropy-coded data is never touched. Each step advances by at least one
//! byte, so the walk is linear in the input and cannot loop.

/// What was wrong with a JPEG header.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum JpegError {
    /// The payload does not start with the SOI marker `FF D8`.
    #[error("payload does not start with the JPEG SOI marker FF D8")]
    NotJpeg,
    /// The data ends before a complete frame header was found.
    #[error("header truncated before the frame header (SOF)")]
    Truncated,
    /// A byte where a marker (`FF xx`) must start is something else.
    #[error("expected a marker at byte {offset}, found {byte:#04x}")]
    ExpectedMarker {
        /// Offset of the offending byte.
        offset: usize,
        /// The byte found.
        byte: u8,
    },
    /// A marker that cannot appear before the frame header (a second SOI, or `FF 00`).
    #[error("unexpected marker {0:#04x} before the frame header")]
    UnexpectedMarker(u8),
    /// Scan data (SOS) or end of image (EOI) came before any frame header.
    #[error("no frame header (SOF) before the first scan or the end of image")]
    NoFrameHeader,
    /// A segment's length field is too small for the segment.
    #[error("segment {marker:#04x} at byte {offset} has invalid length {len}")]
    BadSegmentLength {
        /// The segment's marker.
        marker: u8,
        /// Offset of the length field.
        offset: usize,
        /// The length read.
        len: u16,
    },
    /// A coding process the server's decoder won't take (lossless, hierarchical, arithmetic).
    #[error("unsupported JPEG process (SOF marker {0:#04x}); only baseline, extended and progressive Huffman JPEGs are accepted")]
    UnsupportedProcess(u8),
    /// Sample precision other than 8 bits.
    #[error("{0}-bit samples are unsupported (only 8-bit)")]
    UnsupportedPrecision(u8),
    /// A component count other than 1 (grey), 3 (YCbCr) or 4 (CMYK).
    #[error("{0} colour components (expected 1, 3 or 4)")]
    BadComponents(u8),
    /// A zero width or height (height deferred to a DNL marker is not supported).
    #[error("zero image width or height")]
    ZeroDimension,
}

/// What the frame header says about the image.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct JpegInfo {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Number of colour components (1, 3 or 4).
    pub components: u8,
    /// Progressive (SOF2) rather than sequential (SOF0/SOF1).
    pub progressive: bool,
}

/// Read the dimensions from a JPEG's frame header, checking the structure up to it.
///
/// Accepts SOF0 (baseline), SOF1 (extended sequential) and SOF2 (progressive),
/// all Huffman-coded with 8-bit samples: what common decoders handle.
pub fn parse_header(data: &[u8]) -> Result<JpegInfo, JpegError> {
    if data.get(..2) != Some(&[0xFF, 0xD8][..]) {
        return Err(JpegError::NotJpeg);
    }
    let mut pos = 2;
    loop {
        let byte = *data.get(pos).ok_or(JpegError::Truncated)?;
        if byte != 0xFF {
            return Err(JpegError::ExpectedMarker { offset: pos, byte });
        }
        // Any number of 0xFF fill bytes may precede a marker.
        while data.get(pos) == Some(&0xFF) {
            pos += 1;
        }
        let marker = *data.get(pos).ok_or(JpegError::Truncated)?;
        pos += 1;
        match marker {
            // Standalone markers (TEM, RSTn) carry no length.
            0x01 | 0xD0..=0xD7 => continue,
            0x00 | 0xD8 => return Err(JpegError::UnexpectedMarker(marker)),
            0xD9 | 0xDA => return Err(JpegError::NoFrameHeader),
            _ => {}
        }
        let len_bytes = data.get(pos..pos + 2).ok_or(JpegError::Truncated)?;
        let len = u16::from_be_bytes([len_bytes[0], len_bytes[1]]);
        // The length counts its own two bytes.
        if len < 2 {
            return Err(JpegError::BadSegmentLength {
                marker,
                offset: pos,
                len,
            });
        }
        let end = pos + usize::from(len);
        let body = data.get(pos + 2..end).ok_or(JpegError::Truncated)?;
        match marker {
            0xC0..=0xC2 => return parse_sof(marker, pos, len, body),
            // Other SOFn; 0xC4 (DHT), 0xC8 (JPG) and 0xCC (DAC) are ordinary segments.
            0xC3 | 0xC5..=0xC7 | 0xC9..=0xCB | 0xCD..=0xCF => {
                return Err(JpegError::UnsupportedProcess(marker))
            }
            _ => pos = end,
        }
    }
}

/// Parse a SOF segment body: precision, height, width, component count, then 3 bytes per component.
fn parse_sof(marker: u8, offset: usize, len: u16, body: &[u8]) -> Result<JpegInfo, JpegError> {
    let bad_len = JpegError::BadSegmentLength {
        marker,
        offset,
        len,
    };
    let [precision, h1, h0, w1, w0, components, ..] = *body else {
        return Err(bad_len);
    };
    if body.len() < 6 + 3 * usize::from(components) {
        return Err(bad_len);
    }
    if precision != 8 {
        return Err(JpegError::UnsupportedPrecision(precision));
    }
    if !matches!(components, 1 | 3 | 4) {
        return Err(JpegError::BadComponents(components));
    }
    let height = u32::from(u16::from_be_bytes([h1, h0]));
    let width = u32::from(u16::from_be_bytes([w1, w0]));
    if width == 0 || height == 0 {
        return Err(JpegError::ZeroDimension);
    }
    Ok(JpegInfo {
        width,
        height,
        components,
        progressive: marker == 0xC2,
    })
}

/// Hand-written JPEG headers for tests (the walker never looks past SOF, so no
/// real image data is needed).
#[cfg(test)]
pub(crate) mod testing {
    /// A minimal JPEG: SOI, APP0 (JFIF), DQT, SOFn with the given dims, SOS, a few data bytes, EOI.
    pub(crate) fn jpeg_with_sof(sof: u8, width: u16, height: u16) -> Vec<u8> {
        let mut j = vec![0xFF, 0xD8];
        // APP0 JFIF, length 16.
        j.extend_from_slice(&[0xFF, 0xE0, 0x00, 0x10]);
        j.extend_from_slice(b"JFIF\0");
        j.extend_from_slice(&[1, 1, 0, 0, 1, 0, 1, 0, 0]);
        // DQT, length 67: one 8-bit table of ones.
        j.extend_from_slice(&[0xFF, 0xDB, 0x00, 0x43, 0x00]);
        j.extend_from_slice(&[1; 64]);
        // SOFn, length 17: 8-bit, 3 components.
        j.extend_from_slice(&[0xFF, sof, 0x00, 0x11, 8]);
        j.extend_from_slice(&height.to_be_bytes());
        j.extend_from_slice(&width.to_be_bytes());
        j.extend_from_slice(&[3, 1, 0x22, 0, 2, 0x11, 0, 3, 0x11, 0]);
        // SOS, length 12, then stand-in entropy data and EOI.
        j.extend_from_slice(&[0xFF, 0xDA, 0x00, 0x0C, 3, 1, 0, 2, 0x11, 3, 0x11, 0, 63, 0]);
        j.extend_from_slice(&[0x12, 0x34, 0xFF, 0x00, 0x56]);
        j.extend_from_slice(&[0xFF, 0xD9]);
        j
    }

    /// A minimal baseline (SOF0) JPEG header of the given size.
    pub(crate) fn jpeg(width: u16, height: u16) -> Vec<u8> {
        jpeg_with_sof(0xC0, width, height)
    }
}

#[cfg(test)]
mod tests {
    use super::testing::*;
    use super::*;

    #[test]
    fn reads_baseline_and_progressive_dims() {
        let info = parse_header(&jpeg(640, 480)).unwrap();
        assert_eq!(
            info,
            JpegInfo {
                width: 640,
                height: 480,
                components: 3,
                progressive: false
            }
        );
        let info = parse_header(&jpeg_with_sof(0xC2, 4000, 3000)).unwrap();
        assert_eq!(
            (info.width, info.height, info.progressive),
            (4000, 3000, true)
        );
        assert_eq!(parse_header(&jpeg_with_sof(0xC1, 1, 1)).unwrap().width, 1);
    }

    #[test]
    fn skips_fill_bytes_and_standalone_markers() {
        let mut j = jpeg(320, 240);
        // Insert fill bytes and an RST marker between SOI and APP0.
        j.splice(2..2, [0xFF, 0xD0, 0xFF, 0xFF]);
        assert_eq!(parse_header(&j).unwrap().width, 320);
    }

    #[test]
    fn rejects_non_jpeg() {
        assert_eq!(parse_header(b""), Err(JpegError::NotJpeg));
        assert_eq!(
            parse_header(b"\x89PNG\r\n\x1a\n\0\0\0\rIHDR"),
            Err(JpegError::NotJpeg)
        );
        assert_eq!(
            parse_header(&[0xFF, 0xD8, 0x00]),
            Err(JpegError::ExpectedMarker { offset: 2, byte: 0 })
        );
    }

    #[test]
    fn every_truncation_is_an_error() {
        let j = jpeg(640, 480);
        let sof_end = 2 + 18 + 69 + 19;
        for n in 0..sof_end {
            assert!(parse_header(&j[..n]).is_err(), "prefix of {n} bytes");
        }
        assert!(parse_header(&j[..sof_end]).is_ok());
    }

    #[test]
    fn rejects_scan_or_eoi_before_sof() {
        assert_eq!(
            parse_header(&[0xFF, 0xD8, 0xFF, 0xD9]),
            Err(JpegError::NoFrameHeader)
        );
        assert_eq!(
            parse_header(&[0xFF, 0xD8, 0xFF, 0xDA, 0, 2]),
            Err(JpegError::NoFrameHeader)
        );
        assert_eq!(
            parse_header(&[0xFF, 0xD8, 0xFF, 0xD8]),
            Err(JpegError::UnexpectedMarker(0xD8))
        );
    }

    #[test]
    fn rejects_bad_lengths_and_unsupported_headers() {
        assert!(matches!(
            parse_header(&[0xFF, 0xD8, 0xFF, 0xE0, 0, 1]),
            Err(JpegError::BadSegmentLength { len: 1, .. })
        ));
        // SOF0 too short to hold its fields.
        assert!(matches!(
            parse_header(&[0xFF, 0xD8, 0xFF, 0xC0, 0, 5, 8, 0, 1]),
            Err(JpegError::BadSegmentLength { .. })
        ));
        assert_eq!(
            parse_header(&jpeg_with_sof(0xC3, 64, 64)),
            Err(JpegError::UnsupportedProcess(0xC3))
        );
        assert_eq!(
            parse_header(&jpeg_with_sof(0xC9, 64, 64)),
            Err(JpegError::UnsupportedProcess(0xC9))
        );
        assert_eq!(parse_header(&jpeg(0, 64)), Err(JpegError::ZeroDimension));
        let mut j = jpeg(64, 64);
        let sof = 2 + 18 + 69;
        j[sof + 4] = 12;
        assert_eq!(parse_header(&j), Err(JpegError::UnsupportedPrecision(12)));
        j[sof + 4] = 8;
        j[sof + 9] = 2;
        assert_eq!(parse_header(&j), Err(JpegError::BadComponents(2)));
    }
}
