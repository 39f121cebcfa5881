//! proptest fuzzing of the checkpoint (safetensors) reader, `FeatureNet::from_bytes`.
//!
//! Every case starts from a valid checkpoint of a tiny network and damages it: truncation,
//! bit flips, spliced byte runs, and structural edits of the JSON header (a key deleted, a
//! value replaced by another type or a huge number, a dtype or shape changed, huge shapes,
//! data offsets moved, each metadata field garbled). Property of every case: the reader
//! returns a network that embeds a cloud into finite unit features (or refuses that cloud
//! with an error), or it returns `NetError::Checkpoint` whose message names the file and says
//! what is wrong. Never a panic, and the reader's peak allocation stays within
//! `ALLOC_FACTOR` x the file's length + `ALLOC_SLACK` (a counting global allocator measures
//! it per thread); with the header at most `MAX_HEADER_BYTES` (16 MiB, refused above before
//! anything is read) that bounds what a header can cost.
//!
//! Cases per property: 64 by default (a few seconds in all); `MINKSORT_FUZZ_EXAMPLES=N`
//! runs N each, like the Python fuzz tests.
//!
//! ```text
//! cargo test -p minksort-net --test checkpoint_fuzz
//! MINKSORT_FUZZ_EXAMPLES=5000 cargo test -p minksort-net --release --test checkpoint_fuzz
//! ```

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::Path;

use minksort_net::{Architecture, FeatureNet, NetError};
use proptest::prelude::*;
use serde_json::{json, Value};

// ---- a per-thread counting allocator ------------------------------------------------------

struct Counting;

thread_local! {
    static LIVE: Cell<usize> = const { Cell::new(0) };
    static PEAK: Cell<usize> = const { Cell::new(0) };
}

fn grow(n: usize) {
    // `try_with`: allocations while the thread's locals are being torn down are not counted
    let _ = LIVE.try_with(|l| {
        let v = l.get() + n;
        l.set(v);
        let _ = PEAK.try_with(|p| p.set(p.get().max(v)));
    });
}

fn shrink(n: usize) {
    let _ = LIVE.try_with(|l| l.set(l.get().saturating_sub(n)));
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        grow(layout.size());
        System.alloc(layout)
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        grow(layout.size());
        System.alloc_zeroed(layout)
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        shrink(layout.size());
        System.dealloc(ptr, layout)
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        // counted as if old and new were both live (a moving realloc): an upper bound
        grow(new_size);
        let out = System.realloc(ptr, layout, new_size);
        shrink(layout.size());
        out
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// The stated limit: loading `n` bytes allocates at most `ALLOC_FACTOR * n + ALLOC_SLACK`
/// at its peak (see docs/reliability.md; `worst_case_amplification_is_within_the_limit`
/// measures the worst inputs found).
const ALLOC_FACTOR: usize = 64;
const ALLOC_SLACK: usize = 1 << 20;

/// `FeatureNet::from_bytes` and the peak number of bytes it had allocated at once.
fn load_measured(buf: &[u8], path: &Path) -> (Result<FeatureNet, NetError>, usize) {
    let base = LIVE.with(|l| l.get());
    PEAK.with(|p| p.set(base));
    let out = FeatureNet::from_bytes(buf, path);
    let peak = PEAK.with(|p| p.get()) - base;
    (out, peak)
}

// ---- the valid file and its parts ---------------------------------------------------------

const PATH: &str = "fuzzed/case.safetensors";

fn cases() -> u32 {
    std::env::var("MINKSORT_FUZZ_EXAMPLES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(64)
}

fn tiny_arch() -> Architecture {
    Architecture {
        widths: vec![4, 8],
        strides: vec![1, 2],
        hidden: 8,
        voxel_size: 0.005,
        ..Default::default()
    }
}

fn valid_net() -> FeatureNet {
    let arch = tiny_arch();
    let mut net = FeatureNet::new(arch.clone(), 7).unwrap();
    net.params.init_classifier(&arch, 3, 1);
    net.classes = vec![5, 6, 9];
    net.feature_gate = Some(0.25);
    net.training = Some(json!({"history": {"epochs": [{"loss": 1.5, "acc": 0.25}]}, "note": "x"}));
    net
}

fn valid_bytes() -> Vec<u8> {
    valid_net().to_bytes().unwrap()
}

/// A tomato-sized XYZRGB cloud (a small grid of points) to embed with what loads.
fn cloud() -> Vec<f32> {
    let mut c = Vec::new();
    for i in 0..5 {
        for j in 0..5 {
            let (x, y) = (i as f32 * 0.004, j as f32 * 0.004);
            c.extend_from_slice(&[x, y, 1.0 + 0.002 * (i + j) as f32, 0.8, 0.2, 0.1]);
        }
    }
    c
}

/// The header JSON and the data after it.
fn split(buf: &[u8]) -> (Value, Vec<u8>) {
    let n = u64::from_le_bytes(buf[..8].try_into().unwrap()) as usize;
    let header: Value = serde_json::from_slice(&buf[8..8 + n]).unwrap();
    (header, buf[8 + n..].to_vec())
}

/// Header + data as a safetensors file (length prefix, header padded to 8 bytes).
fn join(header: &Value, data: &[u8]) -> Vec<u8> {
    let mut h = serde_json::to_vec(header).unwrap();
    while !h.len().is_multiple_of(8) {
        h.push(b' ');
    }
    let mut out = (h.len() as u64).to_le_bytes().to_vec();
    out.extend_from_slice(&h);
    out.extend_from_slice(data);
    out
}

/// The property every case must satisfy; `Err` describes the violation.
fn holds(buf: &[u8]) -> Result<(), TestCaseError> {
    let path = Path::new(PATH);
    let (out, peak) = load_measured(buf, path);
    let limit = ALLOC_FACTOR * buf.len() + ALLOC_SLACK;
    prop_assert!(
        peak <= limit,
        "loading {} bytes allocated {peak} bytes at its peak (limit {limit})",
        buf.len()
    );
    match out {
        Ok(net) => {
            // what loads must work: finite unit features, or a clear refusal of the cloud
            let c = cloud();
            match net.embed(&[&c], None) {
                Ok(f) => {
                    prop_assert_eq!(f.len(), net.feature_dim());
                    let n2: f32 = f.iter().map(|x| x * x).sum();
                    prop_assert!(f.iter().all(|x| x.is_finite()) && (n2 - 1.0).abs() < 1e-3);
                }
                Err(e) => prop_assert!(e.to_string().contains("cloud 0"), "{e}"),
            }
        }
        Err(NetError::Checkpoint { path: p, reason }) => {
            prop_assert_eq!(p.as_str(), PATH);
            prop_assert!(!reason.trim().is_empty());
            let msg = NetError::Checkpoint { path: p, reason }.to_string();
            prop_assert!(msg.contains(PATH), "{msg}");
        }
        Err(other) => prop_assert!(false, "not a checkpoint error: {other:?}"),
    }
    Ok(())
}

// ---- mutations ------------------------------------------------------------------------------

/// Values a field can be replaced by: other types, huge and odd numbers, nesting.
fn odd_value() -> impl Strategy<Value = Value> {
    prop_oneof![
        Just(Value::Null),
        Just(json!(true)),
        Just(json!(-1)),
        Just(json!(0)),
        Just(json!(u64::MAX)),
        Just(json!(i64::MIN)),
        Just(json!(1e308)),
        Just(json!(0.5)),
        Just(json!("")),
        Just(json!("nan")),
        Just(json!("1e999")),
        Just(json!("99999999999999999999999999999999999999")),
        Just(json!("-0")),
        Just(json!([])),
        Just(json!({})),
        Just(json!([[[[[[1]]]]]])),
        Just(json!({"a": {"b": [1, "2", null]}})),
        Just(json!("\u{0}\u{ff}\u{202e}")),
        any::<i64>().prop_map(|v| json!(v)),
        "[a-z0-9\\[\\]{}\":,. -]{0,24}".prop_map(Value::String),
    ]
}

/// Huge or degenerate shapes.
fn odd_shape() -> impl Strategy<Value = Value> {
    prop_oneof![
        Just(json!([])),
        Just(json!([0])),
        Just(json!([usize::MAX])),
        Just(json!([1u64 << 32, 1u64 << 32])),
        Just(json!([1u64 << 62, 4])),
        Just(json!([27, 4096, 4096])),
        Just(json!([u64::MAX, u64::MAX, u64::MAX])),
        Just(json!([1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1])),
        Just(json!([-1, 3])),
        Just(json!([1.5])),
        prop::collection::vec(0u64..100_000, 0..5).prop_map(|v| json!(v)),
    ]
}

/// Garbled metadata strings: each field's own kind of garbage.
fn odd_metadata(key: &str) -> BoxedStrategy<String> {
    let arch = |f: fn(&mut Value)| {
        let mut a = serde_json::to_value(tiny_arch()).unwrap();
        f(&mut a);
        a.to_string()
    };
    match key {
        "architecture" => prop_oneof![
            Just(arch(|a| a["widths"] = json!([4096, 4096]))),
            Just(arch(|a| a["widths"] = json!([4, 4097]))),
            Just(arch(|a| a["widths"] = json!([0, 8]))),
            Just(arch(|a| a["widths"] = json!([4, u64::MAX]))),
            Just(arch(|a| a["widths"] = json!(vec![8; 40]))),
            Just(arch(|a| a["strides"] = json!([1, 3]))),
            Just(arch(|a| a["strides"] = json!([1]))),
            Just(arch(|a| a["hidden"] = json!(0))),
            Just(arch(|a| a["hidden"] = json!(1u64 << 40))),
            Just(arch(|a| a["pooling"] = json!("median"))),
            Just(arch(|a| a["voxel_size"] = json!(1e-9))),
            Just(arch(|a| a["voxel_size"] = json!(1e39))),
            Just(arch(|a| a["coord_scale"] = json!(-1.0))),
            Just(arch(|a| {
                a.as_object_mut().unwrap().remove("hidden");
            })),
            Just(arch(|a| a["widths"] = json!([4, 16]))), // valid, but not the tensors'
            Just("[".repeat(10_000)),
            Just(String::new()),
        ]
        .boxed(),
        "classes" => prop_oneof![
            Just("[5,5,9]".to_string()),
            Just("[5,6]".to_string()),
            Just("[5,6,9,10]".to_string()),
            Just("[5,6,1e400]".to_string()),
            Just("[5,6,9.5]".to_string()),
            Just("[5,6,99999999999999999999]".to_string()),
            Just("{\"5\":1}".to_string()),
            Just(format!("[{}]", vec!["1"; 5000].join(","))),
        ]
        .boxed(),
        "feature_dim" | "seed" => prop_oneof![
            Just("-1".to_string()),
            Just("4".to_string()),
            Just("18446744073709551616".to_string()),
            Just("8.0".to_string()),
            Just(" 8".to_string()),
            Just("".to_string()),
        ]
        .boxed(),
        "feature_gate" => prop_oneof![
            Just("nan".to_string()),
            Just("inf".to_string()),
            Just("-0.0".to_string()),
            Just("2.0000001".to_string()),
            Just("-1e-300".to_string()),
            Just("0x1p-3".to_string()),
            Just("Null".to_string()),
        ]
        .boxed(),
        "training" => prop_oneof![
            Just("[".repeat(100_000)),
            Just(format!("{}1{}", "[".repeat(127), "]".repeat(127))),
            Just("{\"history\":".to_string()),
            Just("1e999".to_string()),
            Just("\"\\ud800\"".to_string()),
            Just(format!("[{}]", vec!["0"; 20_000].join(","))),
        ]
        .boxed(),
        _ => prop_oneof![
            Just("minksort-featurenet/2".to_string()),
            Just(String::new())
        ]
        .boxed(),
    }
}

const METADATA_KEYS: [&str; 8] = [
    "format",
    "architecture",
    "voxel_size",
    "feature_dim",
    "classes",
    "seed",
    "feature_gate",
    "training",
];

/// One structural edit of the header.
#[derive(Debug, Clone)]
enum Edit {
    DeleteTensor(usize),
    DeleteMetadata(usize),
    ReplaceTensor(usize, Value),
    ReplaceTensorField(usize, &'static str, Value),
    Dtype(usize, &'static str),
    Shape(usize, Value),
    Offsets(usize, u64, u64),
    Metadata(&'static str, String),
    MetadataValue(usize, Value),
    AddTensor(String, Value),
    ReplaceHeader(Value),
}

fn edit() -> impl Strategy<Value = Edit> {
    let key = || 0usize..64;
    // weighted towards the edits that get past the safetensors layer to our own checks
    // (metadata values must be strings there, and offsets must tile the data exactly)
    prop_oneof![
        8 => prop::sample::select(METADATA_KEYS.to_vec())
            .prop_flat_map(|k| odd_metadata(k).prop_map(move |v| Edit::Metadata(k, v))),
        2 => key().prop_map(Edit::DeleteMetadata),
        2 => (
            key(),
            prop::sample::select(vec!["F16", "BF16", "F64", "I32", "U32", "U8", "BOOL", "F8_E4M3", "X"])
        )
            .prop_map(|(i, d)| Edit::Dtype(i, d)),
        1 => key().prop_map(Edit::DeleteTensor),
        1 => (key(), odd_value()).prop_map(|(i, v)| Edit::ReplaceTensor(i, v)),
        1 => (
            key(),
            prop::sample::select(vec!["dtype", "shape", "data_offsets"]),
            odd_value()
        )
            .prop_map(|(i, f, v)| Edit::ReplaceTensorField(i, f, v)),
        1 => (key(), odd_shape()).prop_map(|(i, s)| Edit::Shape(i, s)),
        1 => (
            key(),
            prop_oneof![Just(0u64), Just(4), Just(1 << 40), Just(u64::MAX), 0u64..20_000],
            prop_oneof![Just(0u64), Just(4), Just(1 << 40), Just(u64::MAX), 0u64..20_000]
        )
            .prop_map(|(i, a, b)| Edit::Offsets(i, a, b)),
        1 => (key(), odd_value()).prop_map(|(i, v)| Edit::MetadataValue(i, v)),
        1 => (
            "[a-z0-9._]{1,12}",
            prop_oneof![
                odd_value(),
                Just(json!({"dtype": "F32", "shape": [1], "data_offsets": [0, 4]}))
            ]
        )
            .prop_map(|(n, v)| Edit::AddTensor(n, v)),
        1 => odd_value().prop_map(Edit::ReplaceHeader),
    ]
}

fn tensor_names(header: &Value) -> Vec<String> {
    header
        .as_object()
        .map(|o| o.keys().filter(|k| *k != "__metadata__").cloned().collect())
        .unwrap_or_default()
}

/// Sets `root[path[0]][path[1]]... = val` where every step is an object (else nothing:
/// serde_json's `IndexMut` would panic on a number or an array).
fn set_in(root: &mut Value, path: &[&str], val: Value) {
    let mut v = root;
    for (k, key) in path.iter().enumerate() {
        let Some(o) = v.as_object_mut() else { return };
        if k + 1 == path.len() {
            o.insert(key.to_string(), val);
            return;
        }
        let Some(next) = o.get_mut(*key) else { return };
        v = next;
    }
}

fn apply(header: &mut Value, e: &Edit) {
    let names = tensor_names(header);
    let name = |i: usize| names.get(i % names.len().max(1)).cloned();
    let meta_key = |i: usize| METADATA_KEYS[i % METADATA_KEYS.len()];
    match e {
        Edit::DeleteTensor(i) => {
            if let (Some(n), Some(o)) = (name(*i), header.as_object_mut()) {
                o.remove(&n);
            }
        }
        Edit::DeleteMetadata(i) => {
            if let Some(m) = header
                .get_mut("__metadata__")
                .and_then(|m| m.as_object_mut())
            {
                m.remove(meta_key(*i));
            }
        }
        Edit::ReplaceTensor(i, v) => {
            if let Some(n) = name(*i) {
                set_in(header, &[&n], v.clone());
            }
        }
        Edit::ReplaceTensorField(i, f, v) => {
            if let Some(n) = name(*i) {
                set_in(header, &[&n, f], v.clone());
            }
        }
        Edit::Dtype(i, d) => {
            if let Some(n) = name(*i) {
                set_in(header, &[&n, "dtype"], json!(d));
            }
        }
        Edit::Shape(i, s) => {
            if let Some(n) = name(*i) {
                set_in(header, &[&n, "shape"], s.clone());
            }
        }
        Edit::Offsets(i, a, b) => {
            if let Some(n) = name(*i) {
                set_in(header, &[&n, "data_offsets"], json!([a, b]));
            }
        }
        Edit::Metadata(k, v) => set_in(header, &["__metadata__", k], json!(v)),
        Edit::MetadataValue(i, v) => set_in(header, &["__metadata__", meta_key(*i)], v.clone()),
        Edit::AddTensor(n, v) => set_in(header, &[n], v.clone()),
        Edit::ReplaceHeader(v) => *header = v.clone(),
    }
}

/// Inserted byte runs: huge or odd numbers and bytes, as the Python fuzz tests use.
const ODD_BYTES: [&[u8]; 9] = [
    b"9999999999999999999999999999999999999999",
    b"-1",
    b"1e999",
    b"nan",
    b"\x00",
    b"\xff\xff\xff\xff\xff\xff\xff\xff",
    b"\"",
    b"{}",
    b"[[[[[[[[",
];

// ---- properties -----------------------------------------------------------------------------

#[test]
fn the_valid_file_loads_and_holds() {
    let buf = valid_bytes();
    eprintln!("valid checkpoint: {} bytes", buf.len());
    let net = FeatureNet::from_bytes(&buf, Path::new(PATH)).unwrap();
    assert_eq!(net.classes, vec![5, 6, 9]);
    holds(&buf).unwrap();
    let (header, data) = split(&buf);
    assert_eq!(join(&header, &data), buf, "split/join must round-trip");
}

#[test]
fn every_truncation_is_an_error_naming_the_file() {
    // exhaustive: every prefix of the (small) valid file
    let buf = valid_bytes();
    for cut in 0..buf.len() {
        match FeatureNet::from_bytes(&buf[..cut], Path::new(PATH)) {
            Err(NetError::Checkpoint { path, .. }) => assert_eq!(path, PATH),
            other => panic!("prefix of {cut} bytes: {other:?}"),
        }
    }
}

#[test]
fn worst_case_amplification_is_within_the_limit() {
    // the metadata that allocates most per byte of file: long JSON arrays of one-digit
    // numbers (a serde_json::Value is 32 bytes per 2-byte "0,"), in `training` and `classes`
    let (mut header, data) = split(&valid_bytes());
    for (key, text) in [
        ("training", format!("[{}]", vec!["0"; 200_000].join(","))),
        ("training", format!("[{}]", vec!["[]"; 200_000].join(","))),
        ("classes", format!("[{}]", vec!["1"; 200_000].join(","))),
        (
            "architecture",
            format!(
                "{{\"widths\":[{}],\"strides\":[1],\"hidden\":8,\"pooling\":\"avg\",\"voxel_size\":0.005,\"coord_scale\":0.05}}",
                vec!["1"; 200_000].join(",")
            ),
        ),
    ] {
        let keep = header["__metadata__"][key].clone();
        header["__metadata__"][key] = json!(text);
        let buf = join(&header, &data);
        let (out, peak) = load_measured(&buf, Path::new(PATH));
        let factor = peak as f64 / buf.len() as f64;
        eprintln!(
            "{key}: {} bytes, peak {peak} bytes ({factor:.1} x), {}",
            buf.len(),
            if out.is_ok() { "loads" } else { "refused" }
        );
        // free-form training metadata loads; 200000 equal class ids and widths do not
        assert_eq!(out.is_ok(), key == "training", "{key}");
        assert!(peak <= ALLOC_FACTOR * buf.len() + ALLOC_SLACK, "{key}: {factor:.1} x");
        header["__metadata__"][key] = keep;
    }
}

#[test]
fn header_length_is_accepted_up_to_max_header_bytes_and_refused_above() {
    use minksort_net::checkpoint::MAX_HEADER_BYTES;
    let (header, data) = split(&valid_bytes());
    // the valid header padded with spaces (which JSON skips without allocating) to exactly
    // the limit, then to 8 bytes more
    let text = serde_json::to_vec(&header).unwrap();
    for (extra, ok) in [(0u64, true), (8, false)] {
        let n = MAX_HEADER_BYTES + extra;
        let mut buf = n.to_le_bytes().to_vec();
        buf.extend_from_slice(&text);
        buf.resize(8 + n as usize, b' ');
        buf.extend_from_slice(&data);
        let (out, peak) = load_measured(&buf, Path::new(PATH));
        match out {
            Ok(net) => {
                assert!(ok, "a header of {n} bytes was accepted");
                assert_eq!(net.classes, vec![5, 6, 9]);
            }
            Err(e) => {
                assert!(!ok, "a header of {n} bytes: {e}");
                let msg = e.to_string();
                assert!(
                    msg.contains(PATH) && msg.contains("MAX_HEADER_BYTES"),
                    "{msg}"
                );
                assert!(peak < 4096, "refused after allocating {peak} bytes");
            }
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: cases(),
        // (integration tests have no lib.rs for proptest's regression files: failures print
        // their minimal input instead)
        failure_persistence: None,
        ..ProptestConfig::default()
    })]

    #[test]
    fn truncated_files_are_errors(cut in 0.0f64..1.0, tail in prop::collection::vec(any::<u8>(), 0..3)) {
        let buf = valid_bytes();
        let mut b = buf[..(cut * buf.len() as f64) as usize].to_vec();
        // a truncated file with a little garbage after the cut
        b.extend_from_slice(&tail);
        prop_assume!(b.len() < buf.len());
        holds(&b)?;
        prop_assert!(FeatureNet::from_bytes(&b, Path::new(PATH)).is_err());
    }

    #[test]
    fn bit_flips_are_errors_or_usable(flips in prop::collection::vec((0.0f64..1.0, 0u8..8), 1..9),
                                      header_only in any::<bool>()) {
        let mut b = valid_bytes();
        let n = u64::from_le_bytes(b[..8].try_into().unwrap()) as usize;
        // half the cases flip bits inside the length prefix and the header, where they matter
        let span = if header_only { 8 + n } else { b.len() };
        for (at, bit) in flips {
            let i = ((at * span as f64) as usize).min(span - 1);
            b[i] ^= 1 << bit;
        }
        holds(&b)?;
    }

    #[test]
    fn spliced_and_deleted_runs_are_errors_or_usable(
        at in 0.0f64..1.0,
        delete in 0usize..64,
        insert in prop::sample::select(ODD_BYTES.to_vec()),
        header_only in any::<bool>(),
    ) {
        let mut b = valid_bytes();
        let n = u64::from_le_bytes(b[..8].try_into().unwrap()) as usize;
        let span = if header_only { 8 + n } else { b.len() };
        let i = ((at * span as f64) as usize).min(span - 1);
        let j = (i + delete).min(b.len());
        b.splice(i..j, insert.iter().copied());
        holds(&b)?;
    }

    #[test]
    fn header_edits_are_errors_or_usable(edits in prop::collection::vec(edit(), 1..4)) {
        let (mut header, data) = split(&valid_bytes());
        for e in &edits {
            apply(&mut header, e);
        }
        holds(&join(&header, &data))?;
    }

    #[test]
    fn reshaped_tensors_are_errors_naming_the_tensor(i in 0usize..64, pick in 0usize..6) {
        // the same number of values in another shape: the data still tiles, so only the
        // check against the architecture can refuse it
        let (mut header, data) = split(&valid_bytes());
        let names = tensor_names(&header);
        let name = names[i % names.len()].clone();
        let old: Vec<u64> = header[&name]["shape"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap()).collect();
        let e: u64 = old.iter().product();
        let mut shapes = vec![vec![e], vec![1, e], vec![e, 1], old.iter().rev().copied().collect()];
        if e.is_multiple_of(2) {
            shapes.push(vec![e / 2, 2]);
            shapes.push(vec![2, e / 2]);
        }
        shapes.retain(|s| *s != old);
        let shape = shapes[pick % shapes.len()].clone();
        header[&name]["shape"] = json!(shape);
        let buf = join(&header, &data);
        holds(&buf)?;
        let msg = FeatureNet::from_bytes(&buf, Path::new(PATH)).unwrap_err().to_string();
        prop_assert!(msg.contains(&format!("tensor {name:?} has shape")), "{msg}");
    }

    #[test]
    fn huge_shapes_with_matching_offsets_are_errors(i in 0usize..64, shape in odd_shape()) {
        // a shape whose size the data offsets agree with: only the architecture (or the
        // buffer's length) can refuse it, never an allocation of its size
        let (mut header, data) = split(&valid_bytes());
        let names = tensor_names(&header);
        let name = &names[i % names.len()];
        let elems = shape.as_array().map(|a| a.iter().try_fold(1u64, |acc, v| v.as_u64().and_then(|x| acc.checked_mul(x))));
        let start = header[name]["data_offsets"][0].as_u64().unwrap();
        if let Some(Some(e)) = elems {
            header[name]["data_offsets"][1] = json!(start.saturating_add(e.saturating_mul(4)));
        }
        header[name]["shape"] = shape;
        holds(&join(&header, &data))?;
    }
}
