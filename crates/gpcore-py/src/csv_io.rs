//! The interchange CSV of docs/formats.md, read and written in Rust (the Python row loop cost
//! about 93 us a frame; this is a few). Only the byte work lives here: splitting lines and
//! cells, parsing and formatting floats. The header (joint names, skeleton) and every error
//! message are Python's (`kinect_recon.io`): errors travel as a `CsvRowError` whose args say what
//! is wrong where, so the one-line messages stay in one place.
//!
//! Lines end at `\n`, `\r\n` or a lone `\r` (Python's universal newlines, which the old reader
//! used); cells are trimmed of whitespace as `str.strip` does.

// The `///` comments below are the Python docstrings (pyo3 copies them).
#![allow(clippy::doc_markdown)]

use std::cmp::Ordering;

use numpy::ndarray::{Array1, Array2, Array3};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArray3, PyReadonlyArray1, PyReadonlyArray2, PyReadonlyArray3, PyUntypedArrayMethods};
use pyo3::create_exception;
use pyo3::exceptions::{PyException, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyBytes;

create_exception!(
    _gpcore,
    CsvRowError,
    PyException,
    "What is wrong in a CSV file: args (kind, line, ...); kinect_recon.io words the message."
);

const NOT_TRACKED: u8 = 0;

/// One problem in a file, with the 1-based line it is on.
#[derive(Debug, Clone, PartialEq)]
enum RowError {
    /// The bytes from this offset on are not UTF-8.
    Utf8 { offset: usize },
    /// A data line with the wrong number of cells.
    Columns { line: usize, got: usize },
    /// An empty `time` or state cell (0-based column).
    Empty { line: usize, col: usize },
    NotNumber { line: usize, col: usize, cell: String },
    BadState { line: usize, col: usize, cell: String },
    /// A `time` cell that is NaN or infinite.
    NotFinite { line: usize, col: usize, cell: String },
    /// A tracked or inferred joint (0-based) with an empty position cell.
    EmptyPosition { line: usize, joint: usize, state: u8 },
    /// A tracked or inferred joint with a NaN or infinite position cell.
    TrackedNotFinite { line: usize, col: usize, cell: String, state: u8 },
    /// A time not after the previous row's.
    Order { line: usize, time: f64, previous: f64, previous_line: usize },
}

impl RowError {
    fn into_py(self) -> PyErr {
        match self {
            Self::Utf8 { offset } => CsvRowError::new_err(("utf8", offset)),
            Self::Columns { line, got } => CsvRowError::new_err(("columns", line, got)),
            Self::Empty { line, col } => CsvRowError::new_err(("empty", line, col)),
            Self::NotNumber { line, col, cell } => CsvRowError::new_err(("number", line, col, cell)),
            Self::BadState { line, col, cell } => CsvRowError::new_err(("state", line, col, cell)),
            Self::NotFinite { line, col, cell } => CsvRowError::new_err(("finite", line, col, cell)),
            Self::EmptyPosition { line, joint, state } => CsvRowError::new_err(("empty_position", line, joint, state)),
            Self::TrackedNotFinite { line, col, cell, state } => {
                CsvRowError::new_err(("tracked_not_finite", line, col, cell, state))
            }
            Self::Order { line, time, previous, previous_line } => {
                CsvRowError::new_err(("order", line, time, previous, previous_line))
            }
        }
    }
}

/// The lines of `text` with their 1-based numbers, ends (`\n`, `\r\n`, lone `\r`) removed.
struct Lines<'a> {
    rest: &'a str,
    line: usize,
}

impl<'a> Iterator for Lines<'a> {
    type Item = (usize, &'a str);

    fn next(&mut self) -> Option<Self::Item> {
        if self.rest.is_empty() {
            return None;
        }
        let bytes = self.rest.as_bytes();
        let end = memchr::memchr2(b'\n', b'\r', bytes).unwrap_or(bytes.len());
        let line = &self.rest[..end];
        let skip = match bytes.get(end) {
            Some(b'\r') if bytes.get(end + 1) == Some(&b'\n') => 2,
            Some(_) => 1,
            None => 0,
        };
        self.rest = &self.rest[end + skip..];
        self.line += 1;
        Some((self.line, line))
    }
}

/// Python's `str.strip()` whitespace: Unicode White_Space plus the separators U+001C-U+001F.
fn strip(s: &str) -> &str {
    // Fast path: a cell that starts and ends with a printable ASCII character has nothing to
    // strip (every character `str.strip` removes is a control, a space or not ASCII).
    match s.as_bytes() {
        [first, .., last] if is_graphic(*first) && is_graphic(*last) => s,
        [only] if is_graphic(*only) => s,
        _ => s.trim_matches(|c: char| c.is_whitespace() || ('\u{1c}'..='\u{1f}').contains(&c)),
    }
}

fn is_graphic(b: u8) -> bool {
    b.is_ascii_graphic()
}

fn is_blank(line: &str) -> bool {
    strip(line).is_empty()
}

/// The text of a file (BOM removed), or where it stops being UTF-8.
fn utf8(raw: &[u8]) -> Result<&str, RowError> {
    let raw = raw.strip_prefix(b"\xef\xbb\xbf").unwrap_or(raw);
    std::str::from_utf8(raw).map_err(|e| RowError::Utf8 { offset: e.valid_up_to() })
}

/// Comments and blank lines up to the header line.
#[derive(Debug, PartialEq)]
struct Prefix<'a> {
    /// Text after `#` of the first comment line, if it comes before the header.
    first_comment: Option<&'a str>,
    /// The header line and its number; `None`: no line but comments and blanks.
    header: Option<(usize, &'a str)>,
}

fn scan_prefix(text: &str) -> Prefix<'_> {
    let mut first_comment = None;
    let mut seen_comment = false;
    for (n, line) in (Lines { rest: text, line: 0 }) {
        if let Some(comment) = line.strip_prefix('#') {
            if !seen_comment {
                first_comment = Some(comment);
            }
            seen_comment = true;
        } else if !is_blank(line) {
            return Prefix { first_comment, header: Some((n, line)) };
        }
    }
    Prefix { first_comment, header: None }
}

/// The data rows, parsed and checked: `(time, values)` with `values` `ncol - 1` per row
/// (x, y, z, state per joint).
#[derive(Debug, Default)]
struct Parsed {
    time: Vec<f64>,
    values: Vec<f64>,
}

fn parse_cell(cell: &str) -> Option<f64> {
    // Rust's parser is correctly rounded, like Python's float(); it also takes inf, infinity
    // and nan in any case with a sign. It refuses Python's digit underscores (1_000), and
    // non-ASCII digits: such a cell is "not a number".
    cell.parse::<f64>().ok()
}

/// Parse the lines after the header (`header_line`, 1-based). Comment and blank lines are
/// skipped anywhere. Per row, checked in this order: the cell count; each cell left to right
/// (empty time or state, not a number, a state other than 0/1/2, a non-finite time); each
/// joint's position given its state (tracked or inferred: no empty or non-finite cell;
/// not tracked: any position, a non-finite one kept as NaN); the time after the previous row's.
fn parse_body(text: &str, header_line: usize, ncol: usize) -> Result<Parsed, RowError> {
    let mut lines = Lines { rest: text, line: 0 };
    for _ in 0..header_line {
        lines.next();
    }
    let n_joints = (ncol - 1) / 4;
    let mut out = Parsed::default();
    let mut row = vec![0.0_f64; ncol];
    // Per position cell: 0 a finite number, 1 empty, 2 non-finite.
    let mut kind = vec![0_u8; ncol];
    let mut cells: Vec<&str> = Vec::with_capacity(ncol);
    let mut previous_line = 0;
    for (line, text) in lines {
        if text.starts_with('#') || is_blank(text) {
            continue;
        }
        cells.clear();
        let mut start = 0;
        for comma in memchr::memchr_iter(b',', text.as_bytes()) {
            cells.push(&text[start..comma]);
            start = comma + 1;
        }
        cells.push(&text[start..]);
        if cells.len() != ncol {
            return Err(RowError::Columns { line, got: cells.len() });
        }
        for (col, raw) in cells.iter().enumerate() {
            let cell = strip(raw);
            let is_state = col > 0 && (col - 1) % 4 == 3;
            if cell.is_empty() {
                if col == 0 || is_state {
                    return Err(RowError::Empty { line, col });
                }
                row[col] = f64::NAN;
                kind[col] = 1;
                continue;
            }
            let Some(v) = parse_cell(cell) else {
                return Err(RowError::NotNumber { line, col, cell: cell.to_string() });
            };
            if is_state && ![0.0, 1.0, 2.0].contains(&v) {
                return Err(RowError::BadState { line, col, cell: cell.to_string() });
            }
            if col == 0 && !v.is_finite() {
                return Err(RowError::NotFinite { line, col, cell: cell.to_string() });
            }
            row[col] = v;
            kind[col] = u8::from(!v.is_finite()) * 2;
        }
        for j in 0..n_joints {
            let base = 1 + 4 * j;
            let state = row[base + 3] as u8;
            for col in base..base + 3 {
                if kind[col] == 0 {
                    continue;
                }
                if state == NOT_TRACKED {
                    row[col] = f64::NAN;
                } else if kind[col] == 1 {
                    return Err(RowError::EmptyPosition { line, joint: j, state });
                } else {
                    return Err(RowError::TrackedNotFinite { line, col, cell: strip(cells[col]).to_string(), state });
                }
            }
        }
        if let Some(&previous) = out.time.last() {
            // Not `row[0] <= previous`: the same test as the old reader's `not t > previous`.
            if row[0].partial_cmp(&previous) != Some(Ordering::Greater) {
                return Err(RowError::Order { line, time: row[0], previous, previous_line });
            }
        }
        out.time.push(row[0]);
        out.values.extend_from_slice(&row[1..]);
        previous_line = line;
    }
    Ok(out)
}

/// Python's `repr(float)` of `x` (not NaN): the shortest text that reads back as the same
/// float64, ties between two shortest candidates to the even digit, fixed notation from 1e-4 up
/// to 1e16 and an exponent of at least two digits outside (`1e-05`, `1.5e+16`). The digits are
/// ryu's (shortest, round-half-even like Python's dtoa); only their layout is Python's. Rust's
/// own `{:?}` rounds such ties up (`...822.63` for Python's `...822.62`), so it is not used.
fn push_repr(out: &mut Vec<u8>, x: f64) {
    // Fast path: ryu's own text is Python's wherever ryu writes fixed notation, except from
    // 1e-5 up to 1e-4, which ryu writes `0.0000ddd` and Python `d.dde-05` (ryu writes fixed
    // for a decimal point position of -4 to 16, Python for -3 to 16; `repr_fast_path_is_python`).
    if x.is_finite() {
        let mut buffer = ryu::Buffer::new();
        let text = buffer.format_finite(x).as_bytes();
        let digits = text.strip_prefix(b"-").unwrap_or(text);
        if !digits.contains(&b'e') && !digits.starts_with(b"0.0000") {
            out.extend_from_slice(text);
            return;
        }
    }
    push_repr_layout(out, x);
}

/// [`push_repr`] laid out from ryu's digits alone (any finite or infinite `x`, not NaN).
fn push_repr_layout(out: &mut Vec<u8>, x: f64) {
    if x.is_infinite() {
        out.extend_from_slice(if x < 0.0 { b"-inf" } else { b"inf" });
        return;
    }
    if x.is_sign_negative() {
        out.push(b'-');
    }
    if x == 0.0 {
        out.extend_from_slice(b"0.0");
        return;
    }
    let mut buffer = ryu::Buffer::new();
    let mut digits = [0_u8; 24];
    let (n, decpt) = ryu_digits(buffer.format_finite(x.abs()).as_bytes(), &mut digits);
    let d = &digits[..n];
    let n = i32::try_from(n).expect("ryu writes at most 17 digits");
    if !(-4 < decpt && decpt <= 16) {
        out.push(d[0]);
        if n > 1 {
            out.push(b'.');
            out.extend_from_slice(&d[1..]);
        }
        let e = decpt - 1;
        out.push(b'e');
        out.push(if e < 0 { b'-' } else { b'+' });
        push_uint(out, e.unsigned_abs(), 2);
    } else if decpt <= 0 {
        out.extend_from_slice(b"0.");
        out.extend(std::iter::repeat_n(b'0', (-decpt) as usize));
        out.extend_from_slice(d);
    } else if decpt >= n {
        out.extend_from_slice(d);
        out.extend(std::iter::repeat_n(b'0', (decpt - n) as usize));
        out.extend_from_slice(b".0");
    } else {
        out.extend_from_slice(&d[..decpt as usize]);
        out.push(b'.');
        out.extend_from_slice(&d[decpt as usize..]);
    }
}

/// `v` in decimal, zero-padded to at least `width` digits.
fn push_uint(out: &mut Vec<u8>, v: u32, width: usize) {
    let mut buf = [0_u8; 10];
    let mut i = buf.len();
    let mut v = v;
    loop {
        i -= 1;
        buf[i] = b'0' + (v % 10) as u8;
        v /= 10;
        if v == 0 && buf.len() - i >= width {
            break;
        }
    }
    out.extend_from_slice(&buf[i..]);
}

/// The significant digits (no leading or trailing zeros) of ryu's text of a positive finite
/// float, into `digits`, and the position of the decimal point: the value is
/// `0.DIGITS * 10^decpt`. ryu writes `1234.5`, `0.0012345`, `1e16` or `1.2345e-7`. Returns
/// (number of digits, decpt).
fn ryu_digits(text: &[u8], digits: &mut [u8; 24]) -> (usize, i32) {
    let mut n = 0;
    let mut int_len = 0_i32;
    let mut in_int = true;
    let mut lead = 0_i32; // leading zeros (of 0.00ddd)
    let mut exponent = 0_i32;
    let mut i = 0;
    while i < text.len() {
        match text[i] {
            b'.' => in_int = false,
            b'e' => {
                let (negative, rest) = match text[i + 1] {
                    b'-' => (true, &text[i + 2..]),
                    _ => (false, &text[i + 1..]),
                };
                let e = rest.iter().fold(0_i32, |acc, &b| acc * 10 + i32::from(b - b'0'));
                exponent = if negative { -e } else { e };
                break;
            }
            b => {
                if in_int {
                    int_len += 1;
                }
                if n == 0 && b == b'0' {
                    lead += 1;
                } else {
                    digits[n] = b;
                    n += 1;
                }
            }
        }
        i += 1;
    }
    while n > 1 && digits[n - 1] == b'0' {
        n -= 1;
    }
    (n, int_len - lead + exponent)
}

/// The data lines (each ending in `\n`) of a sequence: `time` and per joint x, y, z, state;
/// a NaN position is an empty cell.
fn format_rows(time: &[f64], positions: &[f64], states: &[u8], n_joints: usize) -> Vec<u8> {
    // About 8 to 20 characters a value.
    let mut out = Vec::with_capacity(time.len() * (20 + n_joints * 60));
    for (t, &tm) in time.iter().enumerate() {
        if tm.is_nan() {
            out.extend_from_slice(b"nan");
        } else {
            push_repr(&mut out, tm);
        }
        let row = t * n_joints;
        for (p, &state) in positions[row * 3..(row + n_joints) * 3].chunks_exact(3).zip(&states[row..row + n_joints]) {
            for &x in p {
                out.push(b',');
                if !x.is_nan() {
                    push_repr(&mut out, x);
                }
            }
            out.push(b',');
            push_uint(&mut out, u32::from(state), 1);
        }
        out.push(b'\n');
    }
    out
}

/// csv_prefix(raw) -> (first_comment, header_line, header)
///
/// The lines of a CSV file before its data: the text after `#` of the first comment line if it
/// comes before the header (else None), the header's 1-based line number and text (0 and None
/// for a file of comments and blank lines only). Raises CsvRowError("utf8", byte offset) for a
/// file that is not UTF-8 (a BOM is allowed).
#[pyfunction]
pub fn csv_prefix(raw: &Bound<'_, PyBytes>) -> PyResult<(Option<String>, usize, Option<String>)> {
    let text = utf8(raw.as_bytes()).map_err(RowError::into_py)?;
    let prefix = scan_prefix(text);
    let (line, header) = prefix.header.map_or((0, None), |(n, h)| (n, Some(h.to_string())));
    Ok((prefix.first_comment.map(str::to_string), line, header))
}

/// Time (T,), positions (T, J, 3) and states (T, J).
type SequenceArrays<'py> = (Bound<'py, PyArray1<f64>>, Bound<'py, PyArray3<f64>>, Bound<'py, PyArray2<u8>>);

/// csv_rows(raw, header_line, ncol) -> (time, positions, states)
///
/// The data rows after the header of a CSV file of `ncol` columns (1 + 4 per joint), run with
/// the GIL released. Raises CsvRowError(kind, line, ...) for the first thing wrong (see
/// kinect_recon.io for the kinds and their messages). A not-tracked joint's non-finite or empty
/// position is NaN.
#[pyfunction]
pub fn csv_rows<'py>(raw: &Bound<'py, PyBytes>, header_line: usize, ncol: usize) -> PyResult<SequenceArrays<'py>> {
    if ncol == 0 || !(ncol - 1).is_multiple_of(4) {
        return Err(PyValueError::new_err(format!("ncol must be 1 + 4 per joint, got {ncol}")));
    }
    let py = raw.py();
    let bytes = raw.as_bytes();
    let parsed = py
        .detach(|| utf8(bytes).and_then(|text| parse_body(text, header_line, ncol)))
        .map_err(RowError::into_py)?;
    let (t, j) = (parsed.time.len(), (ncol - 1) / 4);
    let mut positions = Vec::with_capacity(t * j * 3);
    let mut states = Vec::with_capacity(t * j);
    for group in parsed.values.chunks_exact(4) {
        positions.extend_from_slice(&group[..3]);
        states.push(group[3] as u8);
    }
    let positions = Array3::from_shape_vec((t, j, 3), positions).expect("t * j * 3 values");
    let states = Array2::from_shape_vec((t, j), states).expect("t * j states");
    Ok((Array1::from_vec(parsed.time).into_pyarray(py), positions.into_pyarray(py), states.into_pyarray(py)))
}

/// csv_format_rows(time, positions, states) -> bytes
///
/// The data lines of a CSV file, each ending in a newline: time and per joint x, y, z, state,
/// every float as Python's repr() writes it (exactly the float64 when read back), a NaN position
/// as an empty cell. Run with the GIL released.
#[pyfunction]
pub fn csv_format_rows<'py>(
    time: PyReadonlyArray1<'py, f64>,
    positions: PyReadonlyArray3<'py, f64>,
    states: PyReadonlyArray2<'py, u8>,
) -> PyResult<Bound<'py, PyBytes>> {
    let py = time.py();
    let (t, ps, ss) = (time.shape()[0], positions.shape(), states.shape());
    if ps[0] != t || ps[2] != 3 || ss != [t, ps[1]] {
        return Err(PyValueError::new_err(format!(
            "time (T,), positions (T, J, 3) and states (T, J) must agree, got ({t},), {ps:?} and {ss:?}"
        )));
    }
    let n_joints = ps[1];
    let (Ok(tm), Ok(pos), Ok(st)) = (time.as_slice(), positions.as_slice(), states.as_slice()) else {
        return Err(PyValueError::new_err("time, positions and states must be C-contiguous arrays"));
    };
    let text = py.detach(|| format_rows(tm, pos, st, n_joints));
    Ok(PyBytes::new(py, &text))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn repr(x: f64) -> String {
        let mut s = Vec::new();
        push_repr(&mut s, x);
        String::from_utf8(s).unwrap()
    }

    /// Marsaglia's xorshift64 from `seed`: random bit patterns for the float tests.
    fn xorshift(seed: u64) -> impl Iterator<Item = u64> {
        std::iter::successors(Some(seed), |&s| {
            let s = s ^ (s << 13);
            let s = s ^ (s >> 7);
            Some(s ^ (s << 17))
        })
        .skip(1)
    }

    #[test]
    fn repr_matches_python() {
        // Python 3.11's repr() of each value.
        let cases = [
            (0.0, "0.0"),
            (-0.0, "-0.0"),
            (1.0, "1.0"),
            (0.1, "0.1"),
            (1e-4, "0.0001"),
            (9.9e-5, "9.9e-05"),
            (1e-5, "1e-05"),
            (1.5e-300, "1.5e-300"),
            (1e16, "1e+16"),
            (9_999_999_999_999_998.0, "9999999999999998.0"),
            (1.234_567_890_123_456_7e22, "1.2345678901234568e+22"),
            (2.5e-7, "2.5e-07"),
            (-2.5e-7, "-2.5e-07"),
            (f64::INFINITY, "inf"),
            (f64::NEG_INFINITY, "-inf"),
            (5e-324, "5e-324"),
            (f64::MAX, "1.7976931348623157e+308"),
            (0.033_333_333_333_333_33, "0.03333333333333333"),
            // An exact tie between two 17-digit candidates: Python (and ryu) take the even one.
            (211_583_342_183_822.0 + 0.625, "211583342183822.62"),
            (123.0, "123.0"),
            (0.001_25, "0.00125"),
            (1e15, "1000000000000000.0"),
            (1.5e-7, "1.5e-07"),
            (1e100, "1e+100"),
        ];
        for (x, want) in cases {
            assert_eq!(repr(x), want, "{x:e}");
        }
    }

    #[test]
    fn repr_fast_path_is_python() {
        // The fast path against the layout from ryu's digits (Python's, `repr_matches_python`),
        // over random bits and every decimal exponent from 1e-30 to 1e30 and the edges of the
        // fixed range.
        let check = |x: f64| {
            let (mut fast, mut layout) = (Vec::new(), Vec::new());
            push_repr(&mut fast, x);
            push_repr_layout(&mut layout, x);
            assert_eq!(fast, layout, "{x:e}");
        };
        for state in xorshift(0x2545_f491_4f6c_dd1d).take(50_000) {
            let x = f64::from_bits(state);
            if x.is_finite() {
                check(x);
            }
            let mantissa = (state >> 11) as f64 / (1_u64 << 53) as f64 + 0.5;
            let e = ((state >> 3) % 61) as i32 - 30;
            check(mantissa * 10f64.powi(e));
            check(-mantissa * 10f64.powi(e));
        }
        // Both sides of each edge of the fixed range, to the neighbouring float.
        let (below, above) = (|x: f64| f64::from_bits(x.to_bits() - 1), |x: f64| f64::from_bits(x.to_bits() + 1));
        for x in [1e-5, 1e-4, 1e-3, 1e15, 1e16, 1e17] {
            for v in [below(x), x, above(x)] {
                check(v);
                check(-v);
            }
        }
        for x in [123.0, 0.0, -0.0, 5e-324, f64::MAX, 0.5, 1.5e-5, 0.000_15] {
            check(x);
        }
    }

    #[test]
    fn repr_reads_back_exactly() {
        for state in xorshift(0x9e37_79b9_7f4a_7c15).take(20_000) {
            let x = f64::from_bits(state);
            if x.is_finite() {
                assert_eq!(repr(x).parse::<f64>().unwrap().to_bits(), x.to_bits());
            }
        }
    }

    #[test]
    fn lines_end_as_python_universal_newlines() {
        let got: Vec<_> = Lines { rest: "a\r\nb\rc\n\nd", line: 0 }.collect();
        assert_eq!(got, vec![(1, "a"), (2, "b"), (3, "c"), (4, ""), (5, "d")]);
    }

    #[test]
    fn prefix_finds_first_comment_and_header() {
        let p = scan_prefix("# skeleton: x\n\n# other\n time,a\n1\n");
        assert_eq!(p.header, Some((4, " time,a")));
        assert_eq!(p.first_comment, Some(" skeleton: x"));
        // The BOM is removed by `utf8`, before this scan.
        let p = scan_prefix(utf8(b"\xef\xbb\xbf# skeleton: y\ntime\n").unwrap());
        assert_eq!((p.first_comment, p.header), (Some(" skeleton: y"), Some((2, "time"))));
        let p = scan_prefix("# only\n   \n");
        assert_eq!(p, Prefix { first_comment: Some(" only"), header: None });
    }

    #[test]
    fn body_parses_and_checks_in_order() {
        let text = "time,a.x,a.y,a.z,a.state\n0,1,2,3,2\n# c\n\n0.5,nan,,inf,0\n";
        let p = parse_body(text, 1, 5).unwrap();
        assert_eq!(p.time, vec![0.0, 0.5]);
        assert_eq!(&p.values[..4], &[1.0, 2.0, 3.0, 2.0]);
        assert!(p.values[4..7].iter().all(|v| v.is_nan()));
        let err = |body: &str| parse_body(&format!("h\n{body}\n"), 1, 5).unwrap_err();
        assert_eq!(err("0,1,2,3"), RowError::Columns { line: 2, got: 4 });
        assert_eq!(err("0,abc,2,3,9"), RowError::NotNumber { line: 2, col: 1, cell: "abc".into() });
        assert_eq!(err("0,1,2,3,1.5"), RowError::BadState { line: 2, col: 4, cell: "1.5".into() });
        assert_eq!(err(",1,2,3,2"), RowError::Empty { line: 2, col: 0 });
        assert_eq!(err("inf,1,2,3,2"), RowError::NotFinite { line: 2, col: 0, cell: "inf".into() });
        assert_eq!(err("0,1,,3,1"), RowError::EmptyPosition { line: 2, joint: 0, state: 1 });
        assert_eq!(err("0,1, NaN ,3,2"), RowError::TrackedNotFinite { line: 2, col: 2, cell: "NaN".into(), state: 2 });
        assert_eq!(
            err("1,1,2,3,2\n1,1,2,3,2"),
            RowError::Order { line: 3, time: 1.0, previous: 1.0, previous_line: 2 }
        );
        assert_eq!(err("1_0,1,2,3,2"), RowError::NotNumber { line: 2, col: 0, cell: "1_0".into() });
    }

    #[test]
    fn not_utf8_is_found_with_its_offset() {
        assert_eq!(utf8(b"ab\xe9cd").unwrap_err(), RowError::Utf8 { offset: 2 });
        assert_eq!(utf8(b"\xef\xbb\xbfab").unwrap(), "ab");
    }

    #[test]
    fn rows_format_as_python_writes_them() {
        let text = format_rows(&[0.0, 1.0 / 30.0], &[1.0, f64::NAN, -2.5e-7, 0.1, 0.2, 0.3], &[0, 2], 1);
        assert_eq!(String::from_utf8(text).unwrap(), "0.0,1.0,,-2.5e-07,0\n0.03333333333333333,0.1,0.2,0.3,2\n");
    }
}
