//! MOTChallenge text files (tracker and ground truth) and their in-memory form.
//!
//! Column layouts accepted (1-based columns, comma- or whitespace-separated):
//! - tracker, 10 columns (MOTChallenge): `frame,id,left,top,width,height,conf,x,y,z`
//!   (x,y,z = -1 there); 13 columns (ours): `frame,id,left,top,width,height,conf,-1,-1,-1,x,y,z`
//!   with the world centre in columns 11-13. Any count from 6 up is read; the world centre is
//!   taken only from 13+ columns.
//! - ground truth, 9 columns (MOTChallenge): `frame,id,left,top,width,height,conf,class,visibility`;
//!   12 columns (ours): the same plus the world centre `x,y,z` in columns 10-12. Columns 7
//!   (conf: 0 = "do not consider") and 8 (class: 1 = pedestrian, the evaluated class) are honoured
//!   as TrackEval's MOTChallenge preprocessing does; missing, they default to 1.

use std::path::Path;

use rayon::prelude::*;

use crate::error::{EvalError, Result};

// ---- parsing ---------------------------------------------------------------------------------
//
// Every line goes through `fast_line` first: one pass over the bytes that accepts only the plain
// form of a line (ASCII decimal numbers separated by commas, or by spaces/tabs, with optional
// spaces/tabs around them, an optional trailing comma, `\n` or `\r\n`) and parses each number with
// `fast_float2` where it stands, without splitting or trimming. Anything else (blank lines, empty
// fields, `nan`/`inf`, other Unicode whitespace, a comma after whitespace-separated fields, words,
// non-ASCII bytes, numbers that are not finite) makes it give up, and the line is parsed again by
// `reference_line`, the straightforward `split`/`trim`/`str::parse` reader, which defines what a
// line means and words every error. So both paths agree on every line by construction: the fast
// one only ever returns numbers the reference one would return (both parsers are correctly
// rounded, so the values are the same bits).
//
// Why fast-float2 (a dependency-free port of Lemire's fast_float): on the 1000-frame x 200-object
// benchmark GT file (20 MB, 1.6 M fields, 17 significant digits as Python's repr writes them),
// one thread, minimum of 30 runs: the previous split/trim/str::parse reader and table building
// 87 ms; this scanner with core's `str::parse` on each field 45 ms; with a hand-written integer +
// Clinger fast path falling back to core 37 ms (most 17-digit mantissas exceed 2^53); with
// lexical-parse-float (3 crates) 29 ms; with fast-float2's `parse_partial` 27 ms.

/// Bytes of a plain line that may separate fields besides the comma.
#[inline]
fn is_blank(b: u8) -> bool {
    b == b' ' || b == b'\t'
}

/// A field that is an integer of at most 15 digits with an optional `-` (frame, id, class,
/// the `-1` columns: half the fields of a file), read directly: `(value, bytes used)`. Such a
/// number is exact in an f64, so this is the value `str::parse` gives (`-0` included).
#[inline]
fn small_integer(text: &[u8]) -> Option<(f64, usize)> {
    let negative = text.first() == Some(&b'-');
    let digits = usize::from(negative);
    let mut n: u64 = 0;
    let mut i = digits;
    while let Some(&b) = text.get(i) {
        if !b.is_ascii_digit() {
            break;
        }
        n = n * 10 + u64::from(b - b'0');
        i += 1;
        if i - digits > 15 {
            return None;
        }
    }
    match text.get(i) {
        _ if i == digits => None,
        Some(b'.' | b'e' | b'E') => None,
        _ => Some((if negative { -(n as f64) } else { n as f64 }, i)),
    }
}

/// Parses the plain line starting at `start` into `out` and returns the index after its end
/// (after the `\n`), or `None` where the reference reader must decide (`out` is then cleared).
#[inline]
fn fast_line(text: &[u8], start: usize, out: &mut Vec<f64>) -> Option<usize> {
    out.clear();
    let n = text.len();
    let mut i = start;
    // None: not decided (one field so far), Some(true): commas, Some(false): whitespace
    let mut commas: Option<bool> = None;
    loop {
        while i < n && is_blank(text[i]) {
            i += 1;
        }
        // a field starts with a digit, '.', '+' or '-' (never "inf"/"nan": not finite, below)
        let first = *text.get(i)?;
        if !(first.is_ascii_digit() || first == b'.' || first == b'-' || first == b'+') {
            break;
        }
        let (value, used) = match small_integer(&text[i..]) {
            Some(parsed) => parsed,
            None => fast_float2::parse_partial::<f64, _>(&text[i..]).ok()?,
        };
        if !value.is_finite() {
            break;
        }
        out.push(value);
        i += used;
        let after_number = i;
        while i < n && is_blank(text[i]) {
            i += 1;
        }
        match text.get(i) {
            None => return Some(n),
            Some(b'\n') => return Some(i + 1),
            Some(b'\r') if text.get(i + 1) == Some(&b'\n') => return Some(i + 2),
            Some(b',') if commas != Some(false) => {
                commas = Some(true);
                i += 1;
                // a trailing comma (then only blanks) ends the line
                let mut j = i;
                while j < n && is_blank(text[j]) {
                    j += 1;
                }
                match text.get(j) {
                    None => return Some(n),
                    Some(b'\n') => return Some(j + 1),
                    Some(b'\r') if text.get(j + 1) == Some(&b'\n') => return Some(j + 2),
                    _ => {}
                }
            }
            // whitespace-separated: a blank must follow the number
            Some(_) if commas != Some(true) && i > after_number => commas = Some(false),
            Some(_) => break,
        }
    }
    out.clear();
    None
}

/// (local line, column, message)
type LineError = (usize, usize, String);

/// The reference reader of one line (without its line ending): comma-separated if it contains a
/// comma (fields trimmed, one trailing empty field allowed), else whitespace-separated; every
/// field through `str::parse::<f64>`. Blank lines give no numbers.
fn reference_line(line: &str, out: &mut Vec<f64>) -> std::result::Result<(), (usize, String)> {
    out.clear();
    if line.trim().is_empty() {
        return Ok(());
    }
    let mut parse_field =
        |field: &str, column: usize| -> std::result::Result<(), (usize, String)> {
            let v: f64 = field
                .parse()
                .map_err(|_| (column, format!("'{field}' is not a number")))?;
            out.push(v);
            Ok(())
        };
    if line.contains(',') {
        let mut fields = line.split(',').map(str::trim).enumerate().peekable();
        while let Some((c, field)) = fields.next() {
            if field.is_empty() && fields.peek().is_none() && c > 0 {
                break; // trailing delimiter
            }
            parse_field(field, c + 1)?;
        }
    } else {
        for (c, field) in line.split_whitespace().enumerate() {
            parse_field(field, c + 1)?;
        }
    }
    Ok(())
}

/// Why parsing bytes failed: an error to report, or bytes that are not UTF-8 (which a file
/// reader reports as such, before anything else).
enum Failure {
    Eval(EvalError),
    NotUtf8,
}

/// Why a chunk stopped: its first bad line, or bytes that are not UTF-8 in a line the fast
/// scanner left to the reference reader (lines it takes are ASCII).
enum ChunkError {
    Line(LineError),
    NotUtf8,
}

/// The line starting at `i` (as `str::lines` gives it) and the index after its end.
fn line_at(bytes: &[u8], i: usize) -> std::result::Result<(&str, usize), ChunkError> {
    let end = match memchr::memchr(b'\n', &bytes[i..]) {
        Some(p) => i + p + 1,
        None => bytes.len(),
    };
    let text = std::str::from_utf8(&bytes[i..end]).map_err(|_| ChunkError::NotUtf8)?;
    Ok((text.lines().next().unwrap_or(""), end))
}

/// Parses and checks the lines of one chunk of text (a whole number of lines, the first being
/// line `first_line` of the file) into `values` (room for its rows of `columns` numbers) and
/// `lines` (their line numbers). Returns the number of rows written (blank
/// lines write none), or why it stopped.
fn parse_chunk(
    bytes: &[u8],
    kind: FileKind,
    columns: usize,
    first_line: usize,
    values: &mut [f64],
    lines: &mut [usize],
) -> std::result::Result<usize, ChunkError> {
    let mut numbers: Vec<f64> = Vec::with_capacity(16);
    let mut slots = values
        .chunks_exact_mut(columns.max(1))
        .zip(lines.iter_mut());
    let mut rows = 0usize;
    let mut i = 0usize;
    let mut line_no = first_line;
    let at_line =
        |line_no: usize| move |(column, message)| ChunkError::Line((line_no, column, message));
    while i < bytes.len() {
        i = match fast_line(bytes, i, &mut numbers) {
            Some(next) => next,
            None => {
                let (line, next) = line_at(bytes, i)?;
                reference_line(line, &mut numbers).map_err(at_line(line_no))?;
                next
            }
        };
        if !numbers.is_empty() {
            check_row(&numbers, columns, kind).map_err(at_line(line_no))?;
            // there is room for every row (see `parse_bytes`); were there not, say so
            let (slot, line) = slots.next().ok_or_else(|| {
                ChunkError::Line((line_no, 1, "internal error: no room for this row".into()))
            })?;
            slot.copy_from_slice(&numbers);
            *line = line_no;
            rows += 1;
        }
        line_no += 1;
    }
    Ok(rows)
}

/// Number of lines of `text` as `str::lines` counts them.
fn line_count(text: &[u8]) -> usize {
    let newlines = memchr::memchr_iter(b'\n', text).count();
    newlines + usize::from(text.last().is_some_and(|&b| b != b'\n'))
}

/// Checks the numbers of one row against the table's column count and the file kind's rules;
/// `Err((column, message))` names the offending column (1-based).
fn check_row(
    v: &[f64],
    columns: usize,
    kind: FileKind,
) -> std::result::Result<(), (usize, String)> {
    if v.len() < 6 {
        return Err((
            v.len() + 1,
            format!(
                "expected at least 6 columns (frame,id,left,top,width,height), found {}",
                v.len()
            ),
        ));
    }
    if v.len() != columns {
        return Err((
            v.len().min(columns) + 1,
            format!("row has {} columns, earlier rows have {columns}", v.len()),
        ));
    }
    if let Some(c) = v.iter().position(|x| !x.is_finite()) {
        return Err((c + 1, format!("value {} is not finite", v[c])));
    }
    let frame = v[0];
    // integer tests by round trips through the integer types (f64::fract/trunc are calls into
    // libm on baseline x86-64, and this runs for every row)
    if !(frame >= 1.0 && frame <= u32::MAX as f64 && (frame as u32) as f64 == frame) {
        return Err((1, format!("frame {frame} is not an integer >= 1")));
    }
    let id = v[1];
    if !((0.0..=9.0e15).contains(&id) && (id as u64) as f64 == id) {
        return Err((2, format!("id {id} is not an integer >= 0")));
    }
    let class = class_of(v);
    match kind {
        FileKind::GroundTruth if !(1..=13).contains(&class) => Err((
            8,
            format!("ground-truth class {class} is not a MOTChallenge class (1-13)"),
        )),
        FileKind::Tracker if v.len() >= 8 && class > 1 => Err((
            8,
            format!("tracker class {class} > 1: TrackEval evaluates a single class (use -1 or 1)"),
        )),
        _ => Ok(()),
    }
}

/// Column 8 as TrackEval reads classes (`astype(int)`: truncation toward zero); 1 if absent.
fn class_of(v: &[f64]) -> i64 {
    // `as` truncates toward zero (the values are finite: checked before)
    v.get(7).map(|&c| c as i64).unwrap_or(1)
}

/// The `MotRow` of a row that passed `check_row`.
fn make_row(v: &[f64], kind: FileKind) -> MotRow {
    let world = match kind {
        FileKind::GroundTruth if v.len() >= 12 => Some([v[9], v[10], v[11]]),
        FileKind::Tracker if v.len() >= 13 => Some([v[10], v[11], v[12]]),
        _ => None,
    };
    MotRow {
        frame: v[0] as u32,
        id: v[1] as u64,
        bbox: [v[2], v[3], v[4], v[5]],
        conf: v.get(6).copied().unwrap_or(1.0),
        class: class_of(v),
        world,
    }
}

/// Which side of the evaluation a table holds (the column meanings differ).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FileKind {
    /// Ground truth: columns 7/8 are conf ("zero marked") and class.
    GroundTruth,
    /// Tracker output: column 7 is the confidence, column 8 a class TrackEval requires <= 1.
    Tracker,
}

/// MOTChallenge class ids that make a matched tracker box disappear instead of counting as a
/// false positive (TrackEval's MOT17 distractors: person_on_vehicle, static_person, distractor,
/// reflection).
pub const DISTRACTOR_CLASSES: [i64; 4] = [2, 7, 8, 12];
/// The evaluated class (pedestrian in MOTChallenge; every tomato in our files).
pub const EVALUATED_CLASS: i64 = 1;

/// One row of a tracker or ground-truth file.
#[derive(Clone, Debug, PartialEq)]
pub struct MotRow {
    /// 1-based frame number.
    pub frame: u32,
    /// Track or object id.
    pub id: u64,
    /// `left, top, width, height` in pixels.
    pub bbox: [f64; 4],
    /// Column 7 (tracker confidence; ground truth: 0 means "not evaluated").
    pub conf: f64,
    /// Column 8 (ground truth class, tracker: unused by the metrics), truncated to an integer.
    pub class: i64,
    /// World centre (metres) when the file carries it.
    pub world: Option<[f64; 3]>,
}

/// The rows of a [`MotTable`] as `MotRow`s, made from the table's numbers on access.
#[derive(Clone, Copy, Debug)]
pub struct Rows<'a> {
    values: &'a [f64],
    columns: usize,
    len: usize,
    kind: FileKind,
}

impl<'a> Rows<'a> {
    /// Number of rows.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether there are no rows.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Row `i` (0-based, file order). Panics if `i >= len()`.
    #[inline]
    pub fn get(&self, i: usize) -> MotRow {
        make_row(
            &self.values[i * self.columns..(i + 1) * self.columns],
            self.kind,
        )
    }

    /// Frame of row `i`.
    #[inline]
    pub fn frame(&self, i: usize) -> u32 {
        self.values[i * self.columns] as u32
    }

    /// Id of row `i`.
    #[inline]
    pub fn id(&self, i: usize) -> u64 {
        self.values[i * self.columns + 1] as u64
    }

    /// `left, top, width, height` of row `i`.
    #[inline]
    pub fn bbox(&self, i: usize) -> [f64; 4] {
        let v = &self.values[i * self.columns + 2..i * self.columns + 6];
        [v[0], v[1], v[2], v[3]]
    }

    /// Column 7 of row `i` (1 if absent).
    #[inline]
    pub fn conf(&self, i: usize) -> f64 {
        if self.columns > 6 {
            self.values[i * self.columns + 6]
        } else {
            1.0
        }
    }

    /// Column 8 of row `i` truncated to an integer (1 if absent).
    #[inline]
    pub fn class(&self, i: usize) -> i64 {
        class_of(&self.values[i * self.columns..(i + 1) * self.columns])
    }

    /// World centre of row `i`, if the table has the columns.
    #[inline]
    pub fn world(&self, i: usize) -> Option<[f64; 3]> {
        let at = match self.kind {
            FileKind::GroundTruth if self.columns >= 12 => 9,
            FileKind::Tracker if self.columns >= 13 => 10,
            _ => return None,
        };
        let v = &self.values[i * self.columns + at..i * self.columns + at + 3];
        Some([v[0], v[1], v[2]])
    }

    /// Every row in file order.
    pub fn iter(&self) -> impl ExactSizeIterator<Item = MotRow> + 'a {
        let (values, columns, kind) = (self.values, self.columns.max(1), self.kind);
        values[..self.len * self.columns]
            .chunks_exact(columns)
            .map(move |v| make_row(v, kind))
    }
}

/// All rows of one file (or array) in their original order, with the line each came from.
///
/// ```
/// use minksort_eval::{FileKind, MotTable};
/// let t = MotTable::parse("1,3,10,20,30,40,1,1,1,0.5,0.2,1.1\n", "gt.txt", FileKind::GroundTruth).unwrap();
/// assert_eq!(t.rows().get(0).world, Some([0.5, 0.2, 1.1]));
/// let err = MotTable::parse("1,3,10,oops,30,40\n", "tr.txt", FileKind::Tracker).unwrap_err();
/// assert_eq!(err.to_string(), "tr.txt: line 1, column 4: 'oops' is not a number");
/// ```
#[derive(Clone, Debug)]
pub struct MotTable {
    /// File name or a caller-chosen label, used in error messages.
    pub source_name: String,
    /// Ground truth or tracker.
    pub kind: FileKind,
    /// Number of columns of every row.
    pub columns: usize,
    /// 1-based line (file) or row (array) number of each row, for error messages.
    pub lines: Vec<usize>,
    /// The numbers of every row as read, row-major (`len() x columns`): the table itself;
    /// [`MotTable::rows`] reads `MotRow`s from it.
    pub values: Vec<f64>,
    /// What `lines` count in messages: "line" (files) or "row" (arrays).
    pub unit: &'static str,
}

impl MotTable {
    /// An empty table (no rows): an empty file.
    pub fn empty(source_name: &str, kind: FileKind) -> Self {
        MotTable {
            source_name: source_name.to_string(),
            kind,
            columns: 0,
            lines: Vec::new(),
            values: Vec::new(),
            unit: "line",
        }
    }

    /// Reads a MOTChallenge text file.
    ///
    /// Files of 1 MiB and more are memory-mapped (pages populated up front) instead of copied
    /// into a buffer: on the 1000-frame benchmark this takes the 42 MB of text out of the
    /// process's fresh memory (a third of its page faults) and saves the kernel's copy. As with
    /// any memory-mapped read, a file truncated by another process *while* it is being read
    /// makes the read fault; files replaced by rename (the atomic writers of this project, and
    /// most tools) are not affected. Anything that cannot be mapped is read normally.
    pub fn read(path: impl AsRef<Path>, kind: FileKind) -> Result<Self> {
        const MAP_FROM: u64 = 1 << 20;
        let path = path.as_ref();
        let io = |source| EvalError::Io {
            path: path.to_path_buf(),
            source,
        };
        let name = path.display().to_string();
        let mut file = std::fs::File::open(path).map_err(io)?;
        let meta = file.metadata().map_err(io)?;
        if meta.is_file() && meta.len() >= MAP_FROM {
            // SAFETY: the map is only read, and only while `file` is open; see above for a file
            // truncated during the read.
            if let Ok(map) = unsafe { memmap2::MmapOptions::new().populate().map(&file) } {
                return Self::parse_bytes(&map, &name, kind).map_err(|e| match e {
                    Failure::Eval(e) => e,
                    // what reading into a String says
                    Failure::NotUtf8 => io(std::io::Error::new(
                        std::io::ErrorKind::InvalidData,
                        "stream did not contain valid UTF-8",
                    )),
                });
            }
        }
        let mut text = String::new();
        std::io::Read::read_to_string(&mut file, &mut text).map_err(io)?;
        Self::parse(&text, &name, kind)
    }

    /// Parses MOTChallenge text. Blank lines are skipped; a trailing delimiter is allowed.
    /// Large texts are split at line boundaries and the chunks parsed and checked in parallel,
    /// each straight into its place in the table; the error reported is the first one in the
    /// file, as if it were read line by line.
    pub fn parse(text: &str, source_name: &str, kind: FileKind) -> Result<Self> {
        Self::parse_bytes(text.as_bytes(), source_name, kind).map_err(|e| match e {
            Failure::Eval(e) => e,
            // a &str is UTF-8
            Failure::NotUtf8 => EvalError::Invalid(format!("{source_name}: not UTF-8")),
        })
    }

    /// `parse` of bytes not yet known to be UTF-8: only the lines the fast scanner leaves to
    /// the reference reader are decoded (the others are ASCII), and the whole text is checked
    /// only when something is wrong, so that bad UTF-8 is reported before any other error, as
    /// reading the file into a `String` first would.
    fn parse_bytes(
        bytes: &[u8],
        source_name: &str,
        kind: FileKind,
    ) -> std::result::Result<Self, Failure> {
        let fail = |e: EvalError| {
            if std::str::from_utf8(bytes).is_err() {
                Failure::NotUtf8
            } else {
                Failure::Eval(e)
            }
        };
        const CHUNK: usize = 256 * 1024;
        let mut table = MotTable::empty(source_name, kind);
        // every row must have the first row's number of columns: read it first
        let mut numbers = Vec::new();
        let (mut i, mut index) = (0usize, 0usize);
        let columns = loop {
            if i >= bytes.len() {
                return Ok(table); // no rows
            }
            let (line, next) = line_at(bytes, i).map_err(|_| Failure::NotUtf8)?;
            if let Err((column, message)) = reference_line(line, &mut numbers) {
                return Err(fail(table.parse_error(index + 1, column, message)));
            }
            if !numbers.is_empty() {
                break numbers.len();
            }
            (i, index) = (next, index + 1);
        };
        let n_chunks = (bytes.len() / CHUNK).clamp(1, 256);
        let mut bounds = vec![0usize];
        for k in 1..n_chunks {
            let from = (k * bytes.len() / n_chunks).max(*bounds.last().unwrap());
            match memchr::memchr(b'\n', &bytes[from..]) {
                Some(p) => bounds.push(from + p + 1),
                None => break,
            }
        }
        bounds.push(bytes.len());
        bounds.dedup();
        let counts: Vec<usize> = bounds
            .par_windows(2)
            .map(|w| line_count(&bytes[w[0]..w[1]]))
            .collect();
        // Room for the rows of each chunk: at most one per line, and a row of `columns` numbers
        // takes at least 2 x columns bytes (a digit and a separator or line end each; one less on
        // a last line without its newline), so a first line of many numbers cannot make the
        // table larger than about 4 bytes per byte of text. Zeroed pages are mapped lazily, by
        // the threads that fill them.
        let room: Vec<usize> = bounds
            .windows(2)
            .zip(&counts)
            .map(|(w, &count)| count.min((w[1] - w[0] + 1) / (2 * columns)))
            .collect();
        let total: usize = room.iter().sum();
        let mut values = vec![0.0f64; total * columns];
        let mut lines = vec![0usize; total];
        let mut jobs = Vec::with_capacity(counts.len());
        let (mut values_rest, mut lines_rest) = (values.as_mut_slice(), lines.as_mut_slice());
        let mut first_line = 1usize;
        for ((w, &count), &slots) in bounds.windows(2).zip(&counts).zip(&room) {
            let (v, vr) = values_rest.split_at_mut(slots * columns);
            let (l, lr) = lines_rest.split_at_mut(slots);
            jobs.push((&bytes[w[0]..w[1]], first_line, v, l));
            (values_rest, lines_rest) = (vr, lr);
            first_line += count;
        }
        let written: Vec<std::result::Result<usize, ChunkError>> = jobs
            .into_par_iter()
            .map(|(chunk, first_line, v, l)| parse_chunk(chunk, kind, columns, first_line, v, l))
            .collect();
        // close the gaps left by blank lines (none in most files)
        let mut rows = 0usize;
        let mut slot = 0usize;
        for (result, &slots) in written.into_iter().zip(&room) {
            let n = match result {
                Ok(n) => n,
                Err(ChunkError::NotUtf8) => return Err(Failure::NotUtf8),
                Err(ChunkError::Line((line, column, message))) => {
                    return Err(fail(table.parse_error(line, column, message)))
                }
            };
            if slot != rows {
                values.copy_within(slot * columns..(slot + n) * columns, rows * columns);
                lines.copy_within(slot..slot + n, rows);
            }
            rows += n;
            slot += slots;
        }
        values.truncate(rows * columns);
        lines.truncate(rows);
        table.columns = if rows > 0 { columns } else { 0 };
        table.values = values;
        table.lines = lines;
        Ok(table)
    }

    /// Builds a table from a row-major `(n, columns)` array in the file column order.
    /// Errors name the row (1-based) as the "line".
    pub fn from_array(
        data: &[f64],
        columns: usize,
        source_name: &str,
        kind: FileKind,
    ) -> Result<Self> {
        let mut table = MotTable::empty(source_name, kind);
        table.unit = "row";
        if data.is_empty() {
            return Ok(table);
        }
        if columns == 0 || !data.len().is_multiple_of(columns) {
            return Err(EvalError::Invalid(format!(
                "{source_name}: {} values do not form rows of {columns} columns",
                data.len()
            )));
        }
        table.columns = columns;
        for (r, row) in data.chunks_exact(columns).enumerate() {
            check_row(row, columns, kind)
                .map_err(|(column, message)| table.parse_error(r + 1, column, message))?;
            table.lines.push(r + 1);
            table.values.extend_from_slice(row);
        }
        Ok(table)
    }

    fn parse_error(&self, line: usize, column: usize, message: String) -> EvalError {
        EvalError::Parse {
            source_name: self.source_name.clone(),
            unit: self.unit,
            line,
            column,
            message,
        }
    }

    /// Number of rows.
    pub fn len(&self) -> usize {
        self.lines.len()
    }

    /// Whether the table has no rows.
    pub fn is_empty(&self) -> bool {
        self.lines.is_empty()
    }

    /// The rows, read from `values` on access (a table keeps its numbers once).
    pub fn rows(&self) -> Rows<'_> {
        Rows {
            values: &self.values,
            columns: self.columns,
            len: self.len(),
            kind: self.kind,
        }
    }

    /// Largest frame number in the table (0 when empty).
    pub fn max_frame(&self) -> u32 {
        let rows = self.rows();
        (0..rows.len()).map(|i| rows.frame(i)).max().unwrap_or(0)
    }

    /// Whether every row carries a world centre.
    pub fn has_world(&self) -> bool {
        let need = match self.kind {
            FileKind::GroundTruth => 12,
            FileKind::Tracker => 13,
        };
        self.is_empty() || self.columns >= need
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_all_column_layouts() {
        let gt9 = "1,3,10,20,30,40,1,1,0.8\n";
        let gt12 = "1,3,10,20,30,40,1,1,1,0.1,0.2,0.3\n";
        let tr10 = "1 5 10 20 30 40 0.9 -1 -1 -1\n";
        let tr13 = "1,5,10,20,30,40,0.9,-1,-1,-1,0.1,0.2,0.3,\n";
        let t = MotTable::parse(gt9, "gt9", FileKind::GroundTruth).unwrap();
        assert_eq!(t.rows().get(0).bbox, [10.0, 20.0, 30.0, 40.0]);
        assert_eq!(t.rows().get(0).world, None);
        let t = MotTable::parse(gt12, "gt12", FileKind::GroundTruth).unwrap();
        assert_eq!(t.rows().get(0).world, Some([0.1, 0.2, 0.3]));
        let t = MotTable::parse(tr10, "tr10", FileKind::Tracker).unwrap();
        assert_eq!((t.rows().get(0).id, t.rows().get(0).world), (5, None));
        let t = MotTable::parse(tr13, "tr13", FileKind::Tracker).unwrap();
        assert_eq!(t.columns, 13);
        assert_eq!(t.rows().get(0).world, Some([0.1, 0.2, 0.3]));
    }

    #[test]
    fn errors_name_file_line_and_column() {
        let tracker_error = |text: &str| {
            MotTable::parse(text, "t", FileKind::Tracker)
                .unwrap_err()
                .to_string()
        };
        let bad = "1,3,10,20,30,40,1,1,1\n\n2,3,10,x,30,40,1,1,1\n";
        let e = MotTable::parse(bad, "gt.txt", FileKind::GroundTruth)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("gt.txt") && e.contains("line 3") && e.contains("column 4"),
            "{e}"
        );
        let e = tracker_error("0,1,1,1,1,1\n");
        assert!(e.contains("column 1"), "{e}");
        let e = tracker_error("1,1.5,1,1,1,1\n");
        assert!(e.contains("column 2"), "{e}");
        let e = tracker_error("1,1,1,1,1\n");
        assert!(e.contains("at least 6") && e.contains("column 6"), "{e}");
        // the line counted past leading blank lines, for a short row and for a bad field of
        // the first row (which sets the column count)
        let e = tracker_error("\n \n1,1,1,1\n");
        assert!(e.contains("line 3") && e.contains("column 5"), "{e}");
        let e = tracker_error("\n \n1,x,1\n");
        assert!(e.contains("line 3") && e.contains("column 2"), "{e}");
        let table = MotTable::parse("1,1,1,1,1,1,1\n", "t", FileKind::Tracker).unwrap();
        assert!(!table.rows().is_empty() && table.rows().len() == 1);
        let table = MotTable::parse("", "t", FileKind::Tracker).unwrap();
        assert!(table.rows().is_empty());
        let e = tracker_error("1,1,1,1,1,1,1\n1,2,1,1,1,1\n");
        assert!(e.contains("line 2") && e.contains("columns"), "{e}");
        let e = tracker_error("1,1,1,1,1,nan\n");
        assert!(e.contains("column 6"), "{e}");
        let e = tracker_error("1,1,1,1,1,1,1,2\n");
        assert!(e.contains("column 8"), "{e}");
        let e = MotTable::parse("1,1,1,1,1,1,1,14,1\n", "g", FileKind::GroundTruth)
            .unwrap_err()
            .to_string();
        assert!(e.contains("column 8"), "{e}");
        // whitespace-separated: the column of a bad field; two numbers without a blank
        // between them ("30-40") are one bad field, not two numbers
        let e = tracker_error("1 3 x 20 30 40 1\n");
        assert!(e.contains("line 1, column 3"), "{e}");
        for text in [
            "1 3 10 20 30-40 1\n",
            "1 3 10 20 30 40 1\n2 3 10 20 30-40 1\n",
        ] {
            let e = tracker_error(text);
            assert!(e.contains("column 5") && e.contains("'30-40'"), "{e}");
        }
    }

    #[test]
    fn the_shortest_rows_fit_the_room_reserved_for_them() {
        // a row of n one-digit numbers takes 2 n bytes with its newline, 2 n - 1 without:
        // the room per chunk, (bytes + 1) / (2 columns), must count the last line's missing
        // newline
        for text in [
            "1,1,1,1,1,1",
            "1,1,1,1,1,1\n2,1,1,1,1,1",
            "1 1 1 1 1 1\n2 1 1 1 1 1",
        ] {
            let t = MotTable::parse(text, "t", FileKind::Tracker).unwrap();
            assert_eq!(t.rows().len(), text.lines().count(), "{text:?}");
            assert_eq!(t.rows().frame(t.rows().len() - 1) as usize, t.rows().len());
        }
    }

    #[test]
    fn a_trailing_comma_and_blanks_may_end_the_text() {
        // the last line without a line ending: the comma and blanks after its last number
        let t = MotTable::parse("1,1,1,1,1,1,1,  ", "t", FileKind::Tracker).unwrap();
        assert_eq!((t.rows().len(), t.columns), (1, 7));
        let t =
            MotTable::parse("1,1,1,1,1,1,1\n2,1,1,1,1,1,1, \t", "t", FileKind::Tracker).unwrap();
        assert_eq!((t.rows().len(), t.columns), (2, 7));
    }

    #[test]
    fn large_texts_parse_in_chunks_with_true_line_numbers() {
        let mut text = String::new();
        for i in 1..=40_000u32 {
            if i % 1000 == 0 {
                text.push('\n'); // blank lines shift the numbering
            }
            text.push_str(&format!(
                "{},{},1.5,2.5,10.25,20.125,1,-1,-1,-1\n",
                i,
                i % 7
            ));
        }
        let t = MotTable::parse(&text, "big", FileKind::Tracker).unwrap();
        assert_eq!(t.len(), 40_000);
        assert_eq!(t.rows().get(39_999).frame, 40_000);
        assert_eq!(t.lines[39_999], 40_000 + 40);
        assert_eq!(t.values.len(), 400_000);
        let bad = text.replacen("35000,0,1.5", "35000,0,x", 1);
        let e = MotTable::parse(&bad, "big", FileKind::Tracker)
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 35035, column 3"), "{e}");
    }

    /// The definition the parser must equal: every line through `reference_line`, rows checked
    /// one by one in file order.
    fn line_by_line(text: &str, kind: FileKind) -> Result<MotTable> {
        let mut table = MotTable::empty("t", kind);
        let mut numbers = Vec::new();
        for (index, line) in text.lines().enumerate() {
            let err = |(column, message)| EvalError::Parse {
                source_name: "t".into(),
                unit: "line",
                line: index + 1,
                column,
                message,
            };
            reference_line(line, &mut numbers).map_err(err)?;
            if numbers.is_empty() {
                continue;
            }
            if table.is_empty() {
                table.columns = numbers.len();
            }
            check_row(&numbers, table.columns, kind).map_err(err)?;
            table.lines.push(index + 1);
            table.values.extend_from_slice(&numbers);
        }
        Ok(table)
    }

    fn assert_same(text: &str, kind: FileKind) {
        let fast = MotTable::parse(text, "t", kind);
        let slow = line_by_line(text, kind);
        match (fast, slow) {
            (Ok(a), Ok(b)) => {
                assert_eq!(
                    a.rows().iter().collect::<Vec<_>>(),
                    b.rows().iter().collect::<Vec<_>>()
                );
                assert_eq!(a.lines, b.lines, "{text:?}");
                assert_eq!(a.columns, b.columns, "{text:?}");
                let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&a.values), bits(&b.values), "{text:?}");
            }
            (Err(a), Err(b)) => assert_eq!(a.to_string(), b.to_string(), "{text:?}"),
            (a, b) => panic!("{text:?}: parse {a:?} but line by line {b:?}"),
        }
    }

    /// The integer fast path itself (its fallback gives the same values, so only this sees
    /// whether it is taken): up to 15 digits with or without `-`, then any non-number byte.
    #[test]
    fn small_integers_take_the_fast_path_up_to_15_digits() {
        type Case = (&'static [u8], Option<(f64, usize)>);
        let cases: [Case; 10] = [
            (b"7", Some((7.0, 1))),
            (b"-1,", Some((-1.0, 2))),
            (b"123456789012345 ", Some((123456789012345.0, 15))),
            (b"-123456789012345\n", Some((-123456789012345.0, 16))),
            (b"-0", Some((-0.0, 2))),
            (b"1234567890123456", None),
            (b"-1234567890123456", None),
            (b"1.5", None),
            (b"2e3", None),
            (b"-", None),
        ];
        for (text, want) in cases {
            let got = small_integer(text);
            assert_eq!(got, want, "{:?}", std::str::from_utf8(text));
            if let Some((v, _)) = got {
                assert_eq!(v.is_sign_negative(), text[0] == b'-');
            }
        }
    }

    #[test]
    fn fast_lines_take_the_plain_forms_and_leave_the_rest() {
        let fast = |line: &str| {
            let mut out = Vec::new();
            fast_line(line.as_bytes(), 0, &mut out).map(|end| (end, out))
        };
        assert_eq!(
            fast("1,2,-3.5,4e-3,.5,+6.\n"),
            Some((21, vec![1.0, 2.0, -3.5, 4e-3, 0.5, 6.0]))
        );
        assert_eq!(fast(" 1 ,\t2 , 3,\r\nx"), Some((13, vec![1.0, 2.0, 3.0])));
        assert_eq!(fast("1 2\t3"), Some((5, vec![1.0, 2.0, 3.0])));
        // a trailing comma, then blanks, ends the line; a lone CR does not
        assert_eq!(fast("1,2, \t\nx"), Some((7, vec![1.0, 2.0])));
        assert_eq!(fast("1,2,\r3"), None);
        // files written on Windows: a CRLF right after the last number, or after blanks
        assert_eq!(fast("1,2\r\nx"), Some((5, vec![1.0, 2.0])));
        assert_eq!(fast("1 2 \r\n"), Some((6, vec![1.0, 2.0])));
        assert_eq!(
            fast("1.5E+2,1e300,-0"),
            Some((15, vec![150.0, 1e300, -0.0]))
        );
        for line in [
            "",
            "\n",
            "  \n",
            "1,,2",
            "1 2,3",
            "1,2 3",
            "nan,1",
            "1,inf",
            "1e,2",
            "1,2\r3",
            "1;2",
            "1\u{a0},2",
            "1,2,\u{3000}",
            "1e999,1",
            "x",
            "0x10,1",
            "1,2,,",
            "1_0,2",
            "1,\u{e9}",
        ] {
            assert_eq!(fast(line), None, "{line:?}");
        }
    }

    #[test]
    fn parse_equals_line_by_line_on_odd_files() {
        let cases = [
            "",
            "\n\n",
            "1,3,10,20,30,40,1,1,1\n",
            "1,3,10,20,30,40,1,1,1",
            "1,3,10,20,30,40,1,1,1\r\n2,3,10,20,30,40,1,1,1\r\n",
            "1,3,10,20,30,40,1,1,1\r",
            "  \n1 3 10 20 30 40 1 1 1\n\t\n2\t3\t10\t20\t30\t40\t1\t1\t1\n",
            "1,3,10,20,30,40,1,1,1,\n2,3, 10 ,20,30,40,1,1,1 ,\n",
            "1,3,10,20,30,40,1,1,1\n2,3,10,20,30,40,1,1\n",
            "1,3,10,20,30,40,1,1,1\n2,3,10,20,30,40,1,1,1,5\n",
            "1,3,10,20,30,40,1,1,1\n2,3,nan,20,30,40,1,1,1\n",
            "1,3,10,20,30,40,1,1,1\n2,3,1e999,20,30,40,1,1,1\n",
            "1,3,10,20,30,40,1,1,1\n2,3,10 20,30,40,1,1,1\n",
            "1,3,10,20,30,40,1,1,1\n2,3,,20,30,40,1,1,1\n",
            "1,3,10,20,30,40,1,1,1\n2,3,10,20,30,40,1,1,1,,\n",
            "1,3,10,20,30,40,1,1,1\n2 3 10 20 30 40 1 1 1\n",
            "1,3,10,20,30,40,1,1,1\n2\u{a0},3,10,20,30,40,1,1,1\n",
            "1,3,10,20,30,40,1,1,1\n2,3,10,20,30,40,1,99,1\n",
            "1,3,10,20,30,40,1,1,1\n2.5,3,10,20,30,40,1,1,1\n",
            "1,3,10,20,30,40,1,1,1\n2,-3,10,20,30,40,1,1,1\n",
            "1,3,10,20,30,40,1,1,1\n2,3,10,20,30,40,1,1,1\n\u{e9}\n",
            "x\n1,3,10,20,30,40,1,1,1\n",
            "1,2,3\n",
            "\n\n1,2,3,4,5,6,7,8,9,10,11\n",
        ];
        for text in cases {
            assert_same(text, FileKind::GroundTruth);
            assert_same(text, FileKind::Tracker);
        }
    }

    proptest::proptest! {
        /// Random files from plain and odd fields, separators and line ends, long enough to be
        /// split into several chunks: the parser gives what reading line by line gives.
        #[test]
        fn parse_equals_line_by_line_on_random_files(
            seed in 0u64..u64::MAX,
            lines in 1usize..60,
            repeat in 1usize..4000,
            odd_rate in proptest::sample::select(vec![0.0, 0.0002, 0.03]),
            bad_length_rate in proptest::sample::select(vec![0.0, 0.0, 0.01, 0.1]),
        ) {
            use rand::{RngExt, SeedableRng};
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            const ODD: [&str; 14] = ["", " ", "nan", "inf", "-inf", "1e", "x", "1 2", ".", "-",
                "1e400", "\u{a0}7", "5e-324", "00012.50"];
            let mut block = String::new();
            for _ in 0..lines {
                let comma = rng.random_bool(0.8);
                let n = if rng.random_bool(1.0 - bad_length_rate) { 13 } else { rng.random_range(0..15) };
                for c in 0..n {
                    if c > 0 {
                        block.push_str(if comma { "," } else if rng.random_bool(0.5) { " " } else { "\t" });
                    }
                    let field = if rng.random_bool(odd_rate) {
                        ODD[rng.random_range(0..ODD.len())].to_string()
                    } else {
                        match (c, rng.random_range(0..4)) {
                            (0, _) => format!("{}", rng.random_range(1..50)),
                            (1, _) => format!("{}", rng.random_range(0..1000)),
                            (7, _) => "-1".to_string(),
                            (_, 0) => format!("{:?}", rng.random_range(-2000.0..2000.0f64)),
                            (_, 1) => format!("{:e}", rng.random_range(-1.0..1.0f64)),
                            (_, 2) => format!("{:.3}", rng.random_range(0.0..100.0f64)),
                            _ => format!("{}", rng.random_range(0..20)),
                        }
                    };
                    block.push_str(&field);
                }
                if comma && rng.random_bool(0.1) {
                    block.push(',');
                }
                block.push_str(if rng.random_bool(0.1) { "\r\n" } else { "\n" });
            }
            // repeated so that large inputs go through several chunks, with true line numbers
            let text = block.repeat(repeat.min(1 + 600_000 / block.len().max(1)));
            assert_same(&text, FileKind::Tracker);
        }
    }

    #[test]
    fn files_read_mapped_or_not_say_the_same() {
        // one table written small (read into a String) and large (memory-mapped, >= 1 MiB)
        let dir = std::env::temp_dir().join(format!("minksort-eval-read-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let row = "1,3,10.5,20,30,40,1,1,1,0.1,0.2,0.3\n";
        let big = |tail: &[u8]| {
            let mut b = row.repeat(40_000).into_bytes();
            b.extend_from_slice(tail);
            b
        };
        let read = |name: &str, bytes: &[u8]| {
            let path = dir.join(name);
            std::fs::write(&path, bytes).unwrap();
            MotTable::read(&path, FileKind::GroundTruth)
                .map_err(|e| e.to_string().replace(&path.display().to_string(), name))
        };
        let t = read("big.txt", &big(b"")).unwrap();
        assert_eq!((t.len(), t.columns), (40_000, 12));
        assert_eq!(
            t.values,
            MotTable::parse(&row.repeat(40_000), "x", FileKind::GroundTruth)
                .unwrap()
                .values
        );
        // a bad field: named with its line, also when it is not ASCII
        let e = read("bad.txt", &big("1,3,\u{e9}\n".as_bytes())).unwrap_err();
        assert_eq!(e, "bad.txt: line 40001, column 3: '\u{e9}' is not a number");
        // bytes that are not UTF-8 win over any other error, wherever they are, as when the file
        // is read into a String
        let mut early_error = b"1,3,x\n".to_vec();
        early_error.extend_from_slice(&big(b"1,3,\xff\n"));
        for (name, bytes) in [("late.txt", big(b"1,3,\xff\n")), ("early.txt", early_error)] {
            let e = read(name, &bytes).unwrap_err();
            assert_eq!(
                e,
                format!("cannot read {name}: stream did not contain valid UTF-8")
            );
            let small = read(name, &bytes[bytes.len() - 100..]).unwrap_err();
            assert_eq!(small, e);
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_wide_first_line_does_not_size_the_table() {
        // 100 000 numbers on line 1, then a million lines of 6: room is bounded by the bytes,
        // not by lines x columns (1e11 numbers)
        let mut text = vec!["1"; 100_000].join(",");
        text.push('\n');
        text.push_str(&"1,2,3,4,5,6\n".repeat(1_000_000));
        let e = MotTable::parse(&text, "w", FileKind::Tracker)
            .unwrap_err()
            .to_string();
        assert_eq!(
            e,
            "w: line 2, column 7: row has 6 columns, earlier rows have 100000"
        );
    }

    #[test]
    fn arrays_check_shape() {
        assert!(MotTable::from_array(&[1.0; 7], 6, "a", FileKind::Tracker).is_err());
        let t = MotTable::from_array(
            &[1.0, 2.0, 0.0, 0.0, 1.0, 1.0],
            6,
            "a",
            FileKind::GroundTruth,
        )
        .unwrap();
        assert_eq!((t.rows().get(0).conf, t.rows().get(0).class), (1.0, 1));
    }
}
