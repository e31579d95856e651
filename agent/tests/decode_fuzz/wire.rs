//! A small msgpack writer, to build maps the crate's own types cannot express (wide ints, float 32
//! scalars, wrong types, missing and unknown fields), and the strategies of raw values built with it.

use agent::env::*;
use proptest::collection::vec;
use proptest::prelude::*;
use proptest::sample::select;

#[derive(Clone, Debug)]
pub(crate) enum W {
    Nil,
    Bool(bool),
    U(u64),
    UWide(u64),
    I(i64),
    F32(f32),
    F64(f64),
    Str(String),
    Bin(Vec<u8>),
    Arr(Vec<W>),
    Map(Vec<(String, W)>),
    /// Bytes already encoded (a value of one of the crate's types).
    Raw(Vec<u8>),
}

fn put(w: &W, out: &mut Vec<u8>) {
    use rmp::encode::*;
    match w {
        W::Nil => write_nil(out).unwrap(),
        W::Bool(b) => write_bool(out, *b).unwrap(),
        W::U(u) => drop(write_uint(out, *u).unwrap()),
        W::UWide(u) => write_u64(out, *u).unwrap(),
        W::I(i) => drop(write_sint(out, *i).unwrap()),
        W::F32(f) => write_f32(out, *f).unwrap(),
        W::F64(f) => write_f64(out, *f).unwrap(),
        W::Str(s) => write_str(out, s).unwrap(),
        W::Bin(b) => write_bin(out, b).unwrap(),
        W::Arr(a) => {
            write_array_len(out, a.len() as u32).unwrap();
            a.iter().for_each(|x| put(x, out));
        }
        W::Map(m) => {
            write_map_len(out, m.len() as u32).unwrap();
            for (k, v) in m {
                write_str(out, k).unwrap();
                put(v, out);
            }
        }
        W::Raw(b) => out.extend(b),
    }
}

pub(crate) fn bytes_of(w: &W) -> Vec<u8> {
    let mut out = Vec::new();
    put(w, &mut out);
    out
}

pub(crate) fn nd(dtype: &str, shape: &[u64], data: Vec<u8>) -> W {
    let shape = W::Arr(shape.iter().map(|&d| W::U(d)).collect());
    W::Map(vec![("dtype".into(), W::Str(dtype.into())), ("shape".into(), shape), ("data".into(), W::Bin(data))])
}

pub(crate) fn entries(kv: &[(&str, W)]) -> W {
    W::Map(kv.iter().map(|(k, v)| (k.to_string(), v.clone())).collect())
}

/// A valid ndarray of small shape.
pub(crate) fn ndarray() -> impl Strategy<Value = NdArray> {
    (select(DType::ALL.to_vec()), vec(0u64..4, 0..4)).prop_flat_map(|(d, s)| nd_of(d, s))
}

pub(crate) fn nd_of(dtype: DType, shape: Vec<u64>) -> impl Strategy<Value = NdArray> {
    let n = shape.iter().product::<u64>() as usize * dtype.itemsize();
    vec(any::<u8>(), n).prop_map(move |data| NdArray { dtype, shape: shape.clone(), data })
}

/// Any valid value, written with wide ints and float 32 scalars too. Map keys start with `k`, so
/// no map is accidentally shaped like an ndarray.
pub(crate) fn any_w() -> impl Strategy<Value = W> {
    let leaf = prop_oneof![
        Just(W::Nil),
        any::<bool>().prop_map(W::Bool),
        any::<u64>().prop_map(W::U),
        any::<u64>().prop_map(W::UWide),
        any::<i64>().prop_map(W::I),
        any::<f32>().prop_map(W::F32),
        any::<f64>().prop_map(W::F64),
        "\\PC{0,6}".prop_map(W::Str),
        vec(any::<u8>(), 0..6).prop_map(W::Bin),
        ndarray().prop_map(|a| W::Raw(encode(&a))),
    ];
    leaf.prop_recursive(3, 24, 4, |inner| {
        prop_oneof![vec(inner.clone(), 0..4).prop_map(W::Arr), vec(("k[a-z]{0,3}", inner), 0..4).prop_map(W::Map)]
    })
}

/// An ndarray-shaped map whose data does not fit its (small) shape.
pub(crate) fn bad_nd() -> impl Strategy<Value = W> {
    (select(DType::ALL.to_vec()), vec(0u64..4, 0..4), vec(any::<u8>(), 0..40))
        .prop_filter("data must not fit", |(d, s, data)| {
            s.iter().product::<u64>() as usize * d.itemsize() != data.len()
        })
        .prop_map(|(d, s, data)| nd(d.name(), &s, data))
}

/// Spaces of a known type and well-typed fields that break a rule of §3, bare and nested.
pub(crate) fn section_3_breakers() -> Vec<W> {
    let typed = |t: &str, kv: &[(&str, W)]| {
        let mut m = vec![("type".to_string(), W::Str(t.into()))];
        m.extend(kv.iter().map(|(k, v)| (k.to_string(), v.clone())));
        W::Map(m)
    };
    let f32s = |v: &[f32]| nd("float32", &[v.len() as u64], v.iter().flat_map(|x| x.to_le_bytes()).collect());
    let i64s = |v: &[i64]| nd("int64", &[v.len() as u64], v.iter().flat_map(|x| x.to_le_bytes()).collect());
    let boxed = |dtype: &str, shape: &[u64], low: W, high: W| {
        let shape = W::Arr(shape.iter().map(|&d| W::U(d)).collect());
        typed("box", &[("dtype", W::Str(dtype.into())), ("shape", shape), ("low", low), ("high", high)])
    };
    let bare = vec![
        typed("discrete", &[("n", W::U(0)), ("start", W::I(-3))]),
        boxed("float32", &[2], f32s(&[0.0, 1.0]), f32s(&[1.0, 0.5])),
        boxed("float32", &[2], f32s(&[0.0, f32::NAN]), f32s(&[1.0, 1.0])),
        boxed("float32", &[2], f32s(&[0.0, 0.0]), f32s(&[1.0, 1.0, 1.0])),
        boxed("float64", &[2], f32s(&[0.0, 0.0]), f32s(&[1.0, 1.0])),
        // Compared as int64: through f64 both bounds would round to 2^62.
        boxed("int64", &[1], i64s(&[(1 << 62) + 1]), i64s(&[1 << 62])),
        typed("multi_discrete", &[("nvec", i64s(&[2, 0])), ("start", i64s(&[0, 0]))]),
        typed("multi_discrete", &[("nvec", i64s(&[2, -1])), ("start", i64s(&[0, 0]))]),
        typed("multi_discrete", &[("nvec", i64s(&[2, 2])), ("start", i64s(&[0]))]),
        typed("multi_discrete", &[("nvec", f32s(&[2.0])), ("start", f32s(&[0.0]))]),
        typed("multi_binary", &[("shape", W::Arr(vec![W::U(1 << 32), W::U(1 << 32)]))]),
    ];
    let nested = bare.iter().flat_map(|s| {
        let ok = typed("discrete", &[("n", W::U(2)), ("start", W::U(0))]);
        [
            typed("tuple", &[("spaces", W::Arr(vec![ok.clone(), s.clone()]))]),
            typed("dict", &[("spaces", W::Map(vec![("ka".into(), ok), ("kb".into(), s.clone())]))]),
        ]
    });
    let nested: Vec<W> = nested.collect();
    bare.into_iter().chain(nested).collect()
}
