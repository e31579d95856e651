//! Property 1: arbitrary bytes and mutated golden replies never panic nor allocate without bound,
//! and every truncation and huge length prefix of a golden reply, and nesting bombs, are refused cheaply.

use agent::env::*;
use proptest::collection::vec;
use proptest::prelude::*;
use proptest::sample::select;

use crate::{config, dec, decoder, golden_replies, probe, probe_all, HUGE};

/// Bytes biased toward msgpack markers, so that maps, arrays and length prefixes are common.
fn wire_bytes() -> impl Strategy<Value = Vec<u8>> {
    let markers = vec![
        0x80, 0x81, 0x83, 0x85, 0x8f, 0x90, 0x91, 0x93, 0xa0, 0xa1, 0xa4, 0xa5, 0xc0, 0xc2, 0xc3, 0xc4, 0xc5, 0xc6,
        0xc7, 0xca, 0xcb, 0xcc, 0xcf, 0xd0, 0xd3, 0xd4, 0xd9, 0xda, 0xdb, 0xdc, 0xdd, 0xde, 0xdf, 0xff,
    ];
    vec(prop_oneof![any::<u8>(), select(markers)], 0..256)
}

#[derive(Clone, Debug)]
enum Edit {
    Truncate(usize),
    Flip(usize, u8),
    Insert(usize, Vec<u8>),
    Overwrite(usize, Vec<u8>),
    Delete(usize, usize),
}

fn edits() -> impl Strategy<Value = Vec<Edit>> {
    let chunk = || prop_oneof![vec(any::<u8>(), 1..6), select(HUGE.to_vec()).prop_map(<[u8]>::to_vec)];
    let edit = prop_oneof![
        any::<usize>().prop_map(Edit::Truncate),
        (any::<usize>(), 1..=255u8).prop_map(|(i, m)| Edit::Flip(i, m)),
        (any::<usize>(), chunk()).prop_map(|(i, c)| Edit::Insert(i, c)),
        (any::<usize>(), chunk()).prop_map(|(i, c)| Edit::Overwrite(i, c)),
        (any::<usize>(), 1..8usize).prop_map(|(i, n)| Edit::Delete(i, n)),
    ];
    vec(edit, 1..4)
}

fn apply(mut b: Vec<u8>, edits: &[Edit]) -> Vec<u8> {
    for e in edits {
        let at = |i: usize, b: &Vec<u8>| i % (b.len() + 1);
        match e {
            Edit::Truncate(i) => b.truncate(at(*i, &b)),
            Edit::Flip(i, m) if !b.is_empty() => {
                let i = i % b.len();
                b[i] ^= m;
            }
            Edit::Flip(..) => {}
            Edit::Insert(i, c) => {
                let i = at(*i, &b);
                b.splice(i..i, c.iter().copied());
            }
            Edit::Overwrite(i, c) => {
                let i = at(*i, &b);
                let end = (i + c.len()).min(b.len());
                b.splice(i..end, c.iter().copied());
            }
            Edit::Delete(i, n) => {
                let i = at(*i, &b);
                b.drain(i..(i + n).min(b.len()));
            }
        }
    }
    b
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn arbitrary_bytes_never_panic_nor_allocate_unboundedly(bytes in wire_bytes()) {
        probe_all(&bytes);
    }

    #[test]
    fn mutated_golden_replies_never_panic_nor_allocate_unboundedly(
        (_kind, bytes) in select(golden_replies()),
        edits in edits(),
    ) {
        probe_all(&apply(bytes, &edits));
    }
}

/// Exhaustive over small edits of every golden reply: every truncation, and a ~4 GiB length
/// prefix inserted at every offset (decoded by its own type and by the generic Value).
#[test]
fn every_truncation_and_huge_prefix_of_every_golden_reply_is_refused_cheaply() {
    for (kind, bytes) in golden_replies() {
        for n in 0..bytes.len() {
            probe_all(&bytes[..n]);
            assert!(decoder(&kind)(&bytes[..n]).is_err(), "{kind} truncated to {n} bytes decoded");
        }
        for at in 0..=bytes.len() {
            for h in HUGE {
                let mut b = bytes.clone();
                b.splice(at..at, h.iter().copied());
                probe(&kind, decoder(&kind), &b);
                probe("Value", dec::<Value>, &b);
            }
        }
    }
}

/// A nesting bomb must be refused by rmp-serde's depth limit (1024), and what the limit lets
/// through must not overflow a 2 MiB stack, the size of the tokio workers that decode replies (an
/// overflow aborts this whole test binary).
#[test]
fn deep_nesting_is_refused_or_decoded_on_a_2_mib_stack() {
    let nested = |open: &[u8], depth: usize| {
        let mut b = open.repeat(depth);
        b.push(0xc0);
        b
    };
    let run = std::thread::Builder::new().stack_size(2 << 20).spawn(move || {
        for open in [&[0x91u8][..], &[0x81, 0xa1, b'a']] {
            probe_all(&nested(open, 100_000));
            assert!(decode::<Value>(&nested(open, 100_000)).is_err());
            assert!(decode::<Value>(&nested(open, 1000)).is_ok());
        }
        // Tuple spaces nested 500 deep (two msgpack levels each), read through serde's buffering
        // of internally tagged enums.
        let mut space = encode(&Space::Discrete { n: 2, start: 0 });
        for _ in 0..500 {
            let mut outer = vec![0x82, 0xa4];
            outer.extend(b"type\xa5tuple\xa6spaces\x91");
            outer.extend(space);
            space = outer;
        }
        probe("Space", dec::<Space>, &space);
        assert!(decode::<Space>(&space).is_ok());
    });
    run.unwrap().join().unwrap();
}
