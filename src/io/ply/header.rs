//! The PLY header: scalar types, elements and their properties, the `format` line, `comment TextureFile`, and
//! where the element data starts. Every error names the file and the header line at fault.

use super::PlyFormat;
use crate::{Error, Result};
use std::path::Path;

/// A PLY scalar type.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    pub(super) fn from_name(name: &str) -> Option<Scalar> {
        Some(match name {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }
    pub(super) fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }
    pub(super) fn is_integer(self) -> bool {
        !matches!(self, Scalar::F32 | Scalar::F64)
    }
    pub(super) fn name(self) -> &'static str {
        match self {
            Scalar::I8 => "char",
            Scalar::U8 => "uchar",
            Scalar::I16 => "short",
            Scalar::U16 => "ushort",
            Scalar::I32 => "int",
            Scalar::U32 => "uint",
            Scalar::F32 => "float",
            Scalar::F64 => "double",
        }
    }
}

#[derive(Clone, Copy, Debug)]
pub(super) enum PropKind {
    Scalar(Scalar),
    List { count: Scalar, item: Scalar },
}

#[derive(Clone, Debug)]
pub(super) struct Property {
    pub(super) name: String,
    pub(super) kind: PropKind,
}

#[derive(Clone, Debug)]
pub(super) struct Element {
    pub(super) name: String,
    pub(super) count: usize,
    pub(super) props: Vec<Property>,
}

impl Element {
    pub(super) fn prop(&self, name: &str) -> Option<usize> {
        self.props.iter().position(|p| p.name == name)
    }
    /// A lower bound on the bytes one entry takes, to cap pre-allocation by the file size.
    pub(super) fn min_entry_bytes(&self, format: PlyFormat) -> usize {
        let n: usize = match format {
            PlyFormat::Ascii => 2 * self.props.len(),
            _ => self
                .props
                .iter()
                .map(|p| match p.kind {
                    PropKind::Scalar(s) => s.size(),
                    PropKind::List { count, .. } => count.size(),
                })
                .sum(),
        };
        n.max(1)
    }
}

#[derive(Debug)]
pub(super) struct Header {
    pub(super) format: PlyFormat,
    pub(super) elements: Vec<Element>,
    pub(super) texture_file: Option<String>,
    /// Byte offset of the first data byte.
    pub(super) data_start: usize,
    /// Number of header lines (so ASCII data line numbers can be given file-relative).
    pub(super) lines: usize,
}

pub(super) fn parse_header(bytes: &[u8], path: &Path) -> Result<Header> {
    let herr = |line: usize, msg: String| Error::parse(path, "header", format!("line {line}: {msg}"));
    let mut pos = 0usize;
    let mut line_no = 0usize;
    let mut format: Option<PlyFormat> = None;
    let mut elements: Vec<Element> = Vec::new();
    let mut texture_file = None;
    loop {
        if pos >= bytes.len() {
            return Err(Error::parse(path, "header", "unexpected end of file before end_header"));
        }
        let end = bytes[pos..].iter().position(|&b| b == b'\n').map_or(bytes.len(), |i| pos + i);
        let raw = &bytes[pos..end];
        pos = (end + 1).min(bytes.len());
        line_no += 1;
        let text = String::from_utf8_lossy(raw);
        let text = text.trim_end_matches('\r');
        if line_no == 1 {
            if text.trim() != "ply" {
                return Err(Error::parse(path, "header", "not a PLY file: the first line must be 'ply'"));
            }
            continue;
        }
        let mut tokens = text.split_whitespace();
        let Some(keyword) = tokens.next() else { continue };
        match keyword {
            "format" => {
                if format.is_some() {
                    return Err(herr(line_no, "second format line".into()));
                }
                let name = tokens.next().unwrap_or("");
                let f = match name {
                    "ascii" => PlyFormat::Ascii,
                    "binary_little_endian" => PlyFormat::BinaryLittleEndian,
                    "binary_big_endian" => PlyFormat::BinaryBigEndian,
                    _ => {
                        return Err(herr(
                            line_no,
                            format!(
                                "unknown format '{}' (expected ascii, binary_little_endian or binary_big_endian)",
                                clip(name)
                            ),
                        ))
                    }
                };
                let version = tokens.next().unwrap_or("");
                if version.parse::<f64>().ok() != Some(1.0) {
                    return Err(herr(
                        line_no,
                        format!("unsupported format version '{}' (expected 1.0)", clip(version)),
                    ));
                }
                format = Some(f);
            }
            "comment" => {
                let rest = text.trim_start().strip_prefix("comment").unwrap_or("").trim();
                if let Some(name) = rest.strip_prefix("TextureFile") {
                    let name = name.trim();
                    if !name.is_empty() {
                        texture_file = Some(name.to_string());
                    }
                }
            }
            "obj_info" => {}
            "element" => {
                let (Some(name), Some(count), None) = (tokens.next(), tokens.next(), tokens.next()) else {
                    return Err(herr(line_no, "expected 'element NAME COUNT'".into()));
                };
                let count: usize = count
                    .parse()
                    .map_err(|_| herr(line_no, format!("element {}: bad count '{}'", clip(name), clip(count))))?;
                if elements.iter().any(|e| e.name == name) {
                    return Err(herr(line_no, format!("element {} declared twice", clip(name))));
                }
                elements.push(Element { name: name.to_string(), count, props: Vec::new() });
            }
            "property" => {
                let Some(element) = elements.last_mut() else {
                    return Err(herr(line_no, "property before any element".into()));
                };
                let parts: Vec<&str> = tokens.collect();
                let ty = |s: &str| {
                    Scalar::from_name(s).ok_or_else(|| herr(line_no, format!("unknown property type '{}'", clip(s))))
                };
                let prop = match parts.as_slice() {
                    ["list", count, item, name] => {
                        let count = ty(count)?;
                        if !count.is_integer() {
                            return Err(herr(
                                line_no,
                                format!("list {}: the count type must be an integer, not {}", clip(name), count.name()),
                            ));
                        }
                        Property { name: name.to_string(), kind: PropKind::List { count, item: ty(item)? } }
                    }
                    [t, name] if *t != "list" => Property { name: name.to_string(), kind: PropKind::Scalar(ty(t)?) },
                    _ => {
                        return Err(herr(
                            line_no,
                            "expected 'property TYPE NAME' or 'property list COUNT_TYPE ITEM_TYPE NAME'".into(),
                        ))
                    }
                };
                element.props.push(prop);
            }
            "end_header" => break,
            other => return Err(herr(line_no, format!("unknown keyword '{}'", clip(other)))),
        }
    }
    let Some(format) = format else {
        return Err(Error::parse(path, "header", "no format line"));
    };
    Ok(Header { format, elements, texture_file, data_start: pos, lines: line_no })
}

/// At most 40 characters of a token, for messages.
pub(super) fn clip(s: &str) -> String {
    if s.chars().count() <= 40 {
        s.to_string()
    } else {
        format!("{}…", s.chars().take(40).collect::<String>())
    }
}
