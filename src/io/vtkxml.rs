//! A reader for VTK's XML formats (`.vtp`, `.vtu`, `.vti`) as ParaView and VTK write them by
//! default: data arrays inline (`ascii`, or `binary` = base64) or appended (`raw` bytes or
//! base64, after `<AppendedData encoding=".." >_`), uncompressed or in blocks compressed with
//! `vtkZLibDataCompressor` or `vtkLZ4DataCompressor`, headers of `UInt32` or `UInt64`, either byte
//! order. vtkio reads only the uncompressed inline forms (and panics on some others), so the
//! XML reading side is ours; legacy `.vtk` stays with vtkio.
//!
//! The layout (VTK's "VTK XML file formats" document): a binary array is a header and the data.
//! Uncompressed, the header is one word, the data's byte count. Compressed, it is
//! `[blocks, block size, last block size (0: full), compressed size of each block...]` and the
//! data the compressed blocks one after the other. In base64, VTK encodes the header and the
//! data as two separately padded streams; some writers encode both as one; both are read.
//!
//! Every size in a file is checked against what the piece's point count says an array holds,
//! and against the bytes there are, before anything is allocated.

use super::vtk::{ArrayData, PointArray};
use super::{IoError, Result};
use base64::Engine;
use std::io::Read;
use std::path::Path;

/// What the reader keeps of a file: its points (flat x, y, z), cell count, point-data arrays
/// and, for ImageData, the grid.
#[derive(Debug, Clone, PartialEq)]
pub struct XmlContent {
    pub kind: String,
    pub points: Vec<f64>,
    pub cells: usize,
    pub arrays: Vec<PointArray>,
    pub image: Option<ImageInfo>,
}

/// An ImageData piece's extent, origin and spacing.
#[derive(Debug, Clone, PartialEq)]
pub struct ImageInfo {
    pub extent: [i64; 6],
    pub origin: [f64; 3],
    pub spacing: [f64; 3],
}

impl ImageInfo {
    pub fn dims(&self) -> [usize; 3] {
        std::array::from_fn(|a| {
            (self.extent[2 * a + 1].saturating_sub(self.extent[2 * a]))
                .saturating_add(1)
                .max(0) as usize
        })
    }
}

#[derive(Clone, Copy, PartialEq)]
enum Compressor {
    None,
    Zlib,
    Lz4,
}

/// The file-wide encoding settings.
struct Layout {
    header: usize,
    big_endian: bool,
    compressor: Compressor,
}

/// A `<DataArray>` as declared, with its inline text.
struct Decl {
    parent: String,
    piece: usize,
    name: String,
    ty: String,
    ncomp: usize,
    format: String,
    offset: usize,
    text: Vec<u8>,
}

/// A `<Piece>`'s counts.
#[derive(Default, Clone)]
struct PieceInfo {
    points: usize,
    cells: usize,
    extent: Option<[i64; 6]>,
}

fn type_size(ty: &str) -> Option<usize> {
    Some(match ty {
        "Int8" | "UInt8" | "Char" => 1,
        "Int16" | "UInt16" => 2,
        "Int32" | "UInt32" | "Float32" => 4,
        "Int64" | "UInt64" | "Float64" => 8,
        _ => return None,
    })
}

/// Reads a VTK XML file.
pub fn read(path: &Path) -> Result<XmlContent> {
    let bytes = std::fs::read(path).map_err(|e| IoError::os(path, e))?;
    parse(path, &bytes)
}

fn attr_map(e: &quick_xml::events::BytesStart) -> Vec<(String, String)> {
    e.attributes()
        .flatten()
        .map(|a| {
            let k = String::from_utf8_lossy(a.key.as_ref()).into_owned();
            let v = a
                .unescape_value()
                .map(|v| v.into_owned())
                .unwrap_or_else(|_| String::from_utf8_lossy(&a.value).into_owned());
            (k, v)
        })
        .collect()
}

fn get<'a>(attrs: &'a [(String, String)], key: &str) -> Option<&'a str> {
    attrs
        .iter()
        .find(|(k, _)| k == key)
        .map(|(_, v)| v.as_str())
}

fn parse_count(path: &Path, attrs: &[(String, String)], key: &str) -> Result<usize> {
    match get(attrs, key) {
        None => Ok(0),
        Some(v) => v
            .trim()
            .parse()
            .map_err(|_| IoError::format(path, format!("{key}=\"{v}\" is not a count"))),
    }
}

fn parse_numbers<const N: usize>(
    path: &Path,
    key: &str,
    v: Option<&str>,
) -> Result<Option<[f64; N]>> {
    let Some(v) = v else { return Ok(None) };
    let x: Vec<f64> = v
        .split_whitespace()
        .map(|t| t.parse::<f64>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|_| IoError::format(path, format!("{key}=\"{v}\" is not {N} numbers")))?;
    if x.len() != N || x.iter().any(|v| !v.is_finite()) {
        return Err(IoError::format(
            path,
            format!("{key}=\"{v}\" is not {N} finite numbers"),
        ));
    }
    Ok(Some(std::array::from_fn(|i| x[i])))
}

/// Parses the bytes of a VTK XML file named `path` (for messages).
pub fn parse(path: &Path, bytes: &[u8]) -> Result<XmlContent> {
    use quick_xml::events::Event;
    // raw appended data may hold any byte: the XML ends where <AppendedData starts
    let app_at = find(bytes, b"<AppendedData");
    let head = &bytes[..app_at.unwrap_or(bytes.len())];
    let mut reader = quick_xml::Reader::from_reader(head);
    reader.config_mut().trim_text(true);
    let mut stack: Vec<String> = Vec::new();
    let mut layout = None;
    let mut kind = String::new();
    let mut image: Option<([f64; 3], [f64; 3], [i64; 6])> = None;
    let mut pieces: Vec<PieceInfo> = Vec::new();
    let mut decls: Vec<Decl> = Vec::new();
    let mut in_array = false;
    loop {
        let ev = match reader.read_event() {
            Ok(ev) => ev,
            // a head cut at <AppendedData leaves its elements open
            Err(_) if app_at.is_some() && reader.buffer_position() as usize >= head.len() => break,
            Err(e) => {
                return Err(IoError::format(
                    path,
                    format!("not a valid VTK XML file ({e})"),
                ))
            }
        };
        let (start, empty) = match &ev {
            Event::Start(e) => (Some(e.clone()), false),
            Event::Empty(e) => (Some(e.clone()), true),
            _ => (None, false),
        };
        if let Some(e) = start {
            let name = String::from_utf8_lossy(e.name().as_ref()).into_owned();
            let attrs = attr_map(&e);
            match name.as_str() {
                "VTKFile" => {
                    let header = match get(&attrs, "header_type").unwrap_or("UInt32") {
                        "UInt32" => 4,
                        "UInt64" => 8,
                        h => {
                            return Err(IoError::format(
                                path,
                                format!("header_type \"{h}\": expected UInt32 or UInt64"),
                            ))
                        }
                    };
                    let compressor = match get(&attrs, "compressor").unwrap_or("") {
                        "" => Compressor::None,
                        "vtkZLibDataCompressor" => Compressor::Zlib,
                        "vtkLZ4DataCompressor" => Compressor::Lz4,
                        c => {
                            return Err(IoError::format(
                                path,
                                format!(
                                    "compressor {c} is not supported (ZLib and LZ4 are): save with \
                                     ParaView's default ZLib compression, LZ4 or none"
                                ),
                            ))
                        }
                    };
                    kind = get(&attrs, "type").unwrap_or("").to_string();
                    layout = Some(Layout {
                        header,
                        big_endian: get(&attrs, "byte_order") == Some("BigEndian"),
                        compressor,
                    });
                }
                "ImageData" if stack.last().map(String::as_str) == Some("VTKFile") => {
                    let origin = parse_numbers::<3>(path, "Origin", get(&attrs, "Origin"))?
                        .unwrap_or([0.0; 3]);
                    let spacing = parse_numbers::<3>(path, "Spacing", get(&attrs, "Spacing"))?
                        .unwrap_or([1.0; 3]);
                    let whole =
                        parse_numbers::<6>(path, "WholeExtent", get(&attrs, "WholeExtent"))?
                            .unwrap_or([0.0; 6]);
                    image = Some((origin, spacing, whole.map(|v| v as i64)));
                }
                "Piece" => {
                    let extent = parse_numbers::<6>(path, "Extent", get(&attrs, "Extent"))?
                        .map(|e| e.map(|v| v as i64));
                    let points = match (&extent, kind.as_str()) {
                        (Some(e), "ImageData") => (0..3)
                            .map(|a| {
                                e[2 * a + 1]
                                    .saturating_sub(e[2 * a])
                                    .saturating_add(1)
                                    .max(0) as usize
                            })
                            .try_fold(1usize, |acc, d| acc.checked_mul(d))
                            .ok_or_else(|| {
                                IoError::format(path, "the piece's extent is too large")
                            })?,
                        _ => parse_count(path, &attrs, "NumberOfPoints")?,
                    };
                    let cells = parse_count(path, &attrs, "NumberOfVerts")?
                        + parse_count(path, &attrs, "NumberOfCells")?;
                    pieces.push(PieceInfo {
                        points,
                        cells,
                        extent,
                    });
                }
                "DataArray" => {
                    let ncomp = match get(&attrs, "NumberOfComponents") {
                        None => 1,
                        Some(_) => parse_count(path, &attrs, "NumberOfComponents")?,
                    };
                    let offset = parse_count(path, &attrs, "offset")?;
                    decls.push(Decl {
                        parent: stack.last().cloned().unwrap_or_default(),
                        piece: pieces.len().saturating_sub(1),
                        name: get(&attrs, "Name").unwrap_or("").to_string(),
                        ty: get(&attrs, "type").unwrap_or("").to_string(),
                        ncomp,
                        format: get(&attrs, "format").unwrap_or("ascii").to_string(),
                        offset,
                        text: Vec::new(),
                    });
                    in_array = !empty;
                }
                _ => {}
            }
            if !empty {
                stack.push(name);
            }
            continue;
        }
        match ev {
            // only the DataArray's own text: ParaView nests <InformationKey> values in it
            Event::Text(t) if in_array && stack.last().map(String::as_str) == Some("DataArray") => {
                if let Some(d) = decls.last_mut() {
                    d.text.extend_from_slice(&t);
                    d.text.push(b' ');
                }
            }
            Event::End(e) => {
                if e.name().as_ref() == b"DataArray" {
                    in_array = false;
                }
                stack.pop();
            }
            Event::Eof => break,
            _ => {}
        }
    }
    let layout =
        layout.ok_or_else(|| IoError::format(path, "not a VTK XML file (no <VTKFile>)"))?;
    if !matches!(kind.as_str(), "PolyData" | "UnstructuredGrid" | "ImageData") {
        return Err(IoError::format(
            path,
            format!("VTK XML type \"{kind}\": expected PolyData, UnstructuredGrid or ImageData"),
        ));
    }
    if pieces.is_empty() {
        return Err(IoError::format(path, "no <Piece> in the file"));
    }
    let appended = match app_at {
        None => None,
        Some(at) => Some(appended_block(path, &bytes[at..])?),
    };
    let total_points: usize = pieces.iter().map(|p| p.points).sum();
    let mut points = Vec::new();
    let mut arrays: Vec<PointArray> = Vec::new();
    for (k, piece) in pieces.iter().enumerate() {
        let mut have_points = false;
        for d in decls.iter().filter(|d| d.piece == k) {
            let is_points = d.parent == "Points";
            if !is_points && d.parent != "PointData" {
                continue;
            }
            let ncomp = if is_points { 3 } else { d.ncomp };
            let data = decode(path, &layout, d, piece.points, ncomp, appended.as_ref())?;
            if is_points {
                points.extend(data.to_f64());
                have_points = true;
            } else if let Some(a) = arrays
                .iter_mut()
                .find(|a| a.name == d.name && a.ncomp == ncomp)
            {
                append(&mut a.data, data);
            } else if k == 0 {
                arrays.push(PointArray {
                    name: d.name.clone(),
                    ncomp,
                    data,
                });
            }
        }
        if kind != "ImageData" && !have_points && piece.points > 0 {
            return Err(IoError::format(
                path,
                format!(
                    "piece {k} has {} points but no <Points> array",
                    piece.points
                ),
            ));
        }
    }
    // an array missing from a later piece would misalign the rest
    if let Some(a) = arrays
        .iter()
        .find(|a| a.data.len() != total_points * a.ncomp)
    {
        return Err(IoError::format(
            path,
            format!("point array '{}' is not in every piece", a.name),
        ));
    }
    let image = match (kind.as_str(), image) {
        ("ImageData", Some((origin, spacing, whole))) => {
            if pieces.len() != 1 {
                return Err(IoError::format(
                    path,
                    format!(
                        "{} pieces: only single-piece ImageData is supported",
                        pieces.len()
                    ),
                ));
            }
            Some(ImageInfo {
                extent: pieces[0].extent.unwrap_or(whole),
                origin,
                spacing,
            })
        }
        ("ImageData", None) => return Err(IoError::format(path, "no <ImageData> element")),
        _ => None,
    };
    Ok(XmlContent {
        kind,
        points,
        cells: pieces.iter().map(|p| p.cells).sum(),
        arrays,
        image,
    })
}

fn append(a: &mut ArrayData, b: ArrayData) {
    match (a, b) {
        (ArrayData::F32(x), ArrayData::F32(y)) => x.extend(y),
        (ArrayData::F64(x), ArrayData::F64(y)) => x.extend(y),
        (ArrayData::I64(x), ArrayData::I64(y)) => x.extend(y),
        (a, b) => {
            let mut v = a.to_f64();
            v.extend(b.to_f64());
            *a = ArrayData::F64(v);
        }
    }
}

fn find(hay: &[u8], needle: &[u8]) -> Option<usize> {
    hay.windows(needle.len()).position(|w| w == needle)
}

/// The appended block's encoding and its bytes after the leading `_`.
struct Appended<'a> {
    base64: bool,
    data: &'a [u8],
}

fn appended_block<'a>(path: &Path, tail: &'a [u8]) -> Result<Appended<'a>> {
    let close =
        find(tail, b">").ok_or_else(|| IoError::format(path, "truncated <AppendedData> tag"))?;
    let tag = String::from_utf8_lossy(&tail[..close]);
    let base64 = if tag.contains("encoding=\"raw\"") {
        false
    } else if tag.contains("encoding=\"base64\"") {
        true
    } else {
        return Err(IoError::format(
            path,
            "<AppendedData> without encoding=\"raw\" or \"base64\"",
        ));
    };
    let rest = &tail[close + 1..];
    let us = rest.iter().position(|&b| b == b'_').ok_or_else(|| {
        IoError::format(path, "<AppendedData> without the '_' that starts its data")
    })?;
    Ok(Appended {
        base64,
        data: &rest[us + 1..],
    })
}

/// A byte source for one array: raw bytes, or base64 text read in separately padded chunks
/// (VTK's way) or as one stream (detected from the header chunk's padding).
enum Source<'a> {
    Raw(&'a [u8]),
    B64(Vec<u8>),
}

fn b64_decode(path: &Path, s: &[u8]) -> Result<Vec<u8>> {
    base64::engine::general_purpose::STANDARD
        .decode(s)
        .map_err(|e| IoError::format(path, format!("bad base64 data ({e})")))
}

fn b64_len(n: usize) -> usize {
    n.div_ceil(3) * 4
}

impl Source<'_> {
    /// Header words and data bytes; `data_len` turns the header into the data's byte count.
    fn split(
        &self,
        path: &Path,
        probe_len: usize,
        header_len: impl Fn(&[u8]) -> Result<usize>,
        data_len: impl Fn(&[u8]) -> Result<usize>,
    ) -> Result<(Vec<u8>, Vec<u8>)> {
        let short = || IoError::format(path, "truncated binary data array");
        match self {
            Source::Raw(b) => {
                let h = header_len(b)?;
                let header = b.get(..h).ok_or_else(short)?.to_vec();
                let n = data_len(&header)?;
                let data = b
                    .get(h..h.checked_add(n).ok_or_else(short)?)
                    .ok_or_else(short)?;
                Ok((header, data.to_vec()))
            }
            Source::B64(s) => {
                let probe = |n: usize| -> Result<Vec<u8>> {
                    b64_decode(path, s.get(..b64_len(n)).ok_or_else(short)?)
                };
                // `probe_len` (a multiple of 3) header bytes decode alone in either layout
                let h = header_len(&probe(probe_len)?)?;
                let hc = b64_len(h);
                let separate = h % 3 == 0 || s.get(hc - 1) == Some(&b'=');
                let header = probe(h)?.get(..h).ok_or_else(short)?.to_vec();
                let n = data_len(&header)?;
                if separate {
                    let end = hc.checked_add(b64_len(n)).ok_or_else(short)?;
                    let data = b64_decode(path, s.get(hc..end).ok_or_else(short)?)?;
                    Ok((header, data))
                } else {
                    let all = probe(h + n)?;
                    Ok((header, all.get(h..h + n).ok_or_else(short)?.to_vec()))
                }
            }
        }
    }
}

fn word(b: &[u8], k: usize, size: usize, big: bool) -> Option<u64> {
    let w = b.get(k * size..(k + 1) * size)?;
    Some(match (size, big) {
        (4, false) => u32::from_le_bytes(w.try_into().ok()?) as u64,
        (4, true) => u32::from_be_bytes(w.try_into().ok()?) as u64,
        (_, false) => u64::from_le_bytes(w.try_into().ok()?),
        (_, true) => u64::from_be_bytes(w.try_into().ok()?),
    })
}

/// Decodes one array of `n` tuples of `ncomp` values.
fn decode(
    path: &Path,
    layout: &Layout,
    d: &Decl,
    n: usize,
    ncomp: usize,
    appended: Option<&Appended>,
) -> Result<ArrayData> {
    let what = if d.name.is_empty() {
        d.parent.clone()
    } else {
        format!("'{}'", d.name)
    };
    let bad = |m: String| IoError::format(path, format!("array {what}: {m}"));
    if ncomp == 0 {
        return Err(bad("NumberOfComponents is 0".into()));
    }
    let size = type_size(&d.ty).ok_or_else(|| bad(format!("unsupported type \"{}\"", d.ty)))?;
    let count = n
        .checked_mul(ncomp)
        .ok_or_else(|| bad("too many values".into()))?;
    let expect = count
        .checked_mul(size)
        .ok_or_else(|| bad("too many values".into()))?;
    if d.format == "ascii" {
        let text =
            std::str::from_utf8(&d.text).map_err(|_| bad("ascii data is not text".into()))?;
        let v: Vec<f64> = text
            .split_ascii_whitespace()
            .map(|t| t.parse::<f64>().map_err(|_| t))
            .collect::<std::result::Result<_, _>>()
            .map_err(|t| {
                let t: String = t.chars().take(24).collect();
                bad(format!("ascii data holds \"{t}\", not a number"))
            })?;
        if v.len() != count {
            return Err(bad(format!(
                "{} values, expected {count} ({n} × {ncomp})",
                v.len()
            )));
        }
        return Ok(typed_from_f64(&d.ty, v));
    }
    let src = match (d.format.as_str(), appended) {
        ("binary", _) => {
            let s: Vec<u8> = d
                .text
                .iter()
                .copied()
                .filter(|b| !b.is_ascii_whitespace())
                .collect();
            Source::B64(s)
        }
        ("appended", Some(a)) if a.base64 => {
            let s = a
                .data
                .get(d.offset..)
                .ok_or_else(|| bad("offset past the appended data".into()))?;
            Source::B64(
                s.iter()
                    .copied()
                    .filter(|b| !b.is_ascii_whitespace())
                    .collect(),
            )
        }
        ("appended", Some(a)) => Source::Raw(
            a.data
                .get(d.offset..)
                .ok_or_else(|| bad("offset past the appended data".into()))?,
        ),
        ("appended", None) => return Err(bad("format=\"appended\" but no <AppendedData>".into())),
        (f, _) => {
            return Err(bad(format!(
                "format \"{f}\": expected ascii, binary or appended"
            )))
        }
    };
    let hs = layout.header;
    let big = layout.big_endian;
    let raw = if layout.compressor == Compressor::None {
        let (_, data) = src.split(
            path,
            0,
            |_| Ok(hs),
            |h| {
                let nb = word(h, 0, hs, big).unwrap_or(0);
                if nb != expect as u64 {
                    return Err(bad(format!(
                        "{nb} bytes, expected {expect} ({n} × {ncomp} × {size})"
                    )));
                }
                Ok(expect)
            },
        )?;
        data
    } else {
        let nblocks = |h: &[u8]| -> Result<usize> {
            let nb =
                word(h, 0, hs, big).ok_or_else(|| bad("truncated compression header".into()))?;
            usize::try_from(nb)
                .ok()
                .filter(|&nb| nb <= expect.max(1))
                .ok_or_else(|| bad(format!("{nb} compressed blocks for {expect} bytes")))
        };
        let (header, blocks) = src.split(
            path,
            3 * hs,
            |h| Ok((3 + nblocks(h)?) * hs),
            |h| {
                let nb = nblocks(h)?;
                let mut sum = 0u64;
                for k in 0..nb {
                    sum = sum.saturating_add(word(h, 3 + k, hs, big).unwrap_or(u64::MAX));
                }
                usize::try_from(sum).map_err(|_| bad("compressed sizes too large".into()))
            },
        )?;
        let nb = nblocks(&header)?;
        let bs = word(&header, 1, hs, big).unwrap_or(0) as usize;
        let last = word(&header, 2, hs, big).unwrap_or(0) as usize;
        let last = if last == 0 { bs } else { last };
        let total = if nb == 0 {
            0
        } else {
            (nb - 1).saturating_mul(bs).saturating_add(last)
        };
        if total != expect {
            return Err(bad(format!(
                "compressed blocks hold {total} bytes, expected {expect}"
            )));
        }
        let mut out = Vec::with_capacity(expect);
        let mut at = 0;
        for k in 0..nb {
            let cs = word(&header, 3 + k, hs, big).unwrap_or(0) as usize;
            let block = &blocks[at..at + cs];
            at += cs;
            let want = if k + 1 == nb { last } else { bs };
            let got = match layout.compressor {
                Compressor::Zlib => {
                    let mut v = Vec::with_capacity(want);
                    flate2::read::ZlibDecoder::new(block)
                        .take(want as u64 + 1)
                        .read_to_end(&mut v)
                        .map_err(|e| bad(format!("zlib block {k} does not decompress ({e})")))?;
                    v
                }
                _ => lz4_flex::block::decompress(block, want)
                    .map_err(|e| bad(format!("LZ4 block {k} does not decompress ({e})")))?,
            };
            if got.len() != want {
                return Err(bad(format!(
                    "block {k} decompresses to {} bytes, expected {want}",
                    got.len()
                )));
            }
            out.extend(got);
        }
        out
    };
    Ok(typed_from_bytes(&d.ty, &raw, big))
}

fn typed_from_f64(ty: &str, v: Vec<f64>) -> ArrayData {
    match ty {
        "Float32" => ArrayData::F32(v.into_iter().map(|x| x as f32).collect()),
        "Float64" => ArrayData::F64(v),
        _ => ArrayData::I64(v.into_iter().map(|x| x as i64).collect()),
    }
}

fn typed_from_bytes(ty: &str, b: &[u8], big: bool) -> ArrayData {
    macro_rules! conv {
        ($t:ty, $n:expr) => {
            b.chunks_exact($n).map(|c| {
                let a: [u8; $n] = c.try_into().unwrap();
                if big {
                    <$t>::from_be_bytes(a)
                } else {
                    <$t>::from_le_bytes(a)
                }
            })
        };
    }
    match ty {
        "Float32" => ArrayData::F32(conv!(f32, 4).collect()),
        "Float64" => ArrayData::F64(conv!(f64, 8).collect()),
        "Int8" => ArrayData::I64(b.iter().map(|&x| x as i8 as i64).collect()),
        "UInt8" | "Char" => ArrayData::I64(b.iter().map(|&x| x as i64).collect()),
        "Int16" => ArrayData::I64(conv!(i16, 2).map(i64::from).collect()),
        "UInt16" => ArrayData::I64(conv!(u16, 2).map(i64::from).collect()),
        "Int32" => ArrayData::I64(conv!(i32, 4).map(i64::from).collect()),
        "UInt32" => ArrayData::I64(conv!(u32, 4).map(i64::from).collect()),
        "Int64" => ArrayData::I64(conv!(i64, 8).collect()),
        _ => ArrayData::I64(conv!(u64, 8).map(|x| x as i64).collect()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn b64(b: &[u8]) -> String {
        base64::engine::general_purpose::STANDARD.encode(b)
    }

    fn le32(v: &[f32]) -> Vec<u8> {
        v.iter().flat_map(|x| x.to_le_bytes()).collect()
    }

    fn vtp(body: &str, attrs: &str, tail: &[u8]) -> Vec<u8> {
        let mut s = format!(
            "<?xml version=\"1.0\"?>\n<VTKFile type=\"PolyData\" version=\"1.0\" \
             byte_order=\"LittleEndian\" {attrs}>\n<PolyData>\n<Piece NumberOfPoints=\"2\" \
             NumberOfVerts=\"2\">\n{body}\n</Piece>\n</PolyData>\n"
        )
        .into_bytes();
        if tail.is_empty() {
            s.extend_from_slice(b"</VTKFile>\n");
        } else {
            s.extend_from_slice(b"<AppendedData encoding=\"raw\">\n_");
            s.extend_from_slice(tail);
            s.extend_from_slice(b"\n</AppendedData>\n</VTKFile>\n");
        }
        s
    }

    const PTS: [f32; 6] = [0.0, 1.0, 2.0, 3.0, 4.5, -5.0];

    fn check(c: &XmlContent) {
        assert_eq!(c.points, PTS.map(f64::from).to_vec());
        assert_eq!(c.cells, 2);
    }

    #[test]
    fn ascii_and_binary_separate_and_joint_base64() {
        let p = Path::new("t.vtp");
        let ascii = vtp(
            "<Points><DataArray type=\"Float32\" NumberOfComponents=\"3\" format=\"ascii\">0 1 2 3 4.5 -5</DataArray></Points>\
             <PointData><DataArray type=\"Int32\" Name=\"id\" format=\"ascii\">7 -8</DataArray></PointData>",
            "",
            b"",
        );
        let c = parse(p, &ascii).unwrap();
        check(&c);
        assert_eq!(c.arrays[0].data, ArrayData::I64(vec![7, -8]));
        let data = le32(&PTS);
        for joint in [false, true] {
            let header = (data.len() as u32).to_le_bytes();
            let text = if joint {
                b64(&[&header[..], &data[..]].concat())
            } else {
                b64(&header) + &b64(&data)
            };
            let f = vtp(
                &format!("<Points><DataArray type=\"Float32\" NumberOfComponents=\"3\" format=\"binary\">\n  {text}\n</DataArray></Points>"),
                "header_type=\"UInt32\"",
                b"",
            );
            check(&parse(p, &f).unwrap());
        }
    }

    /// Two zlib blocks (5 and 1 values): the block header's sizes are used as written.
    #[test]
    fn zlib_and_lz4_blocks_raw_appended_with_uint64_headers() {
        use std::io::Write;
        let p = Path::new("t.vtp");
        let data = le32(&PTS);
        let (a, b) = data.split_at(16);
        for comp in ["vtkZLibDataCompressor", "vtkLZ4DataCompressor"] {
            let z = |x: &[u8]| -> Vec<u8> {
                if comp.contains("ZLib") {
                    let mut e =
                        flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::default());
                    e.write_all(x).unwrap();
                    e.finish().unwrap()
                } else {
                    lz4_flex::block::compress(x)
                }
            };
            let (za, zb) = (z(a), z(b));
            let mut tail: Vec<u8> = [2u64, 16, 8, za.len() as u64, zb.len() as u64]
                .iter()
                .flat_map(|w| w.to_le_bytes())
                .collect();
            tail.extend(&za);
            tail.extend(&zb);
            let f = vtp(
                "<Points><DataArray type=\"Float32\" NumberOfComponents=\"3\" format=\"appended\" offset=\"0\"/></Points>",
                &format!("header_type=\"UInt64\" compressor=\"{comp}\""),
                &tail,
            );
            check(&parse(p, &f).unwrap());
            // a lying block size is an error naming the array, not an allocation
            let mut lie = tail.clone();
            lie[8..16].copy_from_slice(&(1u64 << 60).to_le_bytes());
            let e = parse(p, &vtp(
                "<Points><DataArray type=\"Float32\" NumberOfComponents=\"3\" format=\"appended\" offset=\"0\"/></Points>",
                &format!("header_type=\"UInt64\" compressor=\"{comp}\""),
                &lie,
            ))
            .unwrap_err()
            .to_string();
            assert!(e.contains("t.vtp") && e.contains("expected 24"), "{e}");
            // a file cut short inside the data
            let f = vtp(
                "<Points><DataArray type=\"Float32\" NumberOfComponents=\"3\" format=\"appended\" offset=\"0\"/></Points>",
                &format!("header_type=\"UInt64\" compressor=\"{comp}\""),
                &tail,
            );
            assert!(parse(p, &f[..f.len() - 40]).is_err());
        }
    }

    #[test]
    fn wrong_counts_and_types_are_errors() {
        let p = Path::new("t.vtp");
        let f = vtp(
            "<Points><DataArray type=\"Float32\" NumberOfComponents=\"3\" format=\"ascii\">0 1 2 3 4.5</DataArray></Points>",
            "",
            b"",
        );
        assert!(parse(p, &f)
            .unwrap_err()
            .to_string()
            .contains("5 values, expected 6"));
        let f = vtp(
            "<Points><DataArray type=\"Float128\" NumberOfComponents=\"3\" format=\"ascii\">0 1 2 3 4.5 -5</DataArray></Points>",
            "",
            b"",
        );
        assert!(parse(p, &f).unwrap_err().to_string().contains("Float128"));
        let f = vtp("", "compressor=\"vtkLZMADataCompressor\"", b"");
        assert!(parse(p, &f).unwrap_err().to_string().contains("LZMA"));
        assert!(parse(p, b"<html></html>").is_err());
    }
}
