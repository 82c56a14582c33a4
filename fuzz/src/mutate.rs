//! Mutations: what turns a seed into a new input. Byte-level (flips, interesting bytes,
//! arithmetic, truncation, deletion, insertion, duplication), structured (a known length or
//! count field of the seed's layout set to an edge value: 0, the limit and its neighbours, the
//! bytes that really follow, all ones), splices of two seeds, and for text formats token-level
//! edits (a number replaced by an edge number, a dictionary token inserted, lines duplicated,
//! dropped or swapped). A few are stacked per input.

use rand::seq::IndexedRandom;
use rand::Rng;

/// A little-endian integer field of a seed's layout: where it is and how wide (1, 2, 4, 8).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Field {
    /// Byte offset.
    pub at: usize,
    /// Width, bytes.
    pub width: u8,
}

/// One seed input and what is known about its layout.
#[derive(Debug, Clone, Default)]
pub struct Seed {
    /// The bytes.
    pub bytes: Vec<u8>,
    /// Its header, length and count fields (binary formats).
    pub fields: Vec<Field>,
}

impl Seed {
    /// A seed with no known fields.
    pub fn raw(bytes: Vec<u8>) -> Self {
        Seed {
            bytes,
            fields: Vec::new(),
        }
    }
}

/// How a target's inputs are mutated.
#[derive(Debug, Clone, Copy)]
pub struct Grammar {
    /// Values worth trying in fields: the decoder's declared limits.
    pub limits: &'static [u64],
    /// Text format: tokens worth inserting (empty: a binary format).
    pub dictionary: &'static [&'static str],
}

/// Numbers at the edges of the integer and float types, as text.
const EDGE_NUMBERS: &[&str] = &[
    "0",
    "-0",
    "1",
    "-1",
    "2",
    "255",
    "256",
    "65535",
    "65536",
    "2147483647",
    "2147483648",
    "-2147483649",
    "4294967295",
    "4294967296",
    "9223372036854775807",
    "9223372036854775808",
    "-9223372036854775809",
    "18446744073709551615",
    "18446744073709551616",
    "1e39",
    "-1e39",
    "1e309",
    "1e-46",
    "0.5",
    "-0.0",
    "3.4028235e38",
    "nan",
    "NaN",
    "inf",
    "-inf",
    "1e400",
    "0x10",
    "00001",
];

/// Bytes worth writing somewhere.
const EDGE_BYTES: &[u8] = &[
    0, 1, 2, 0x7f, 0x80, 0xfe, 0xff, b'\n', b' ', b'"', b'[', b'{',
];

/// `input`, mutated by a few stacked mutations drawn from `rng`; `seeds` is the pool splices
/// draw their second parent from.
pub fn mutate(rng: &mut impl Rng, seed: &Seed, seeds: &[Seed], grammar: &Grammar) -> Vec<u8> {
    let mut out = seed.bytes.clone();
    // Mostly one or two mutations, sometimes many (as AFL's havoc stacks them).
    let stack = 1 << rng.random_range(0..4u32);
    for _ in 0..rng.random_range(1..=stack) {
        let text = !grammar.dictionary.is_empty();
        match rng.random_range(0..if text { 14 } else { 11 }) {
            0 => flip_bit(rng, &mut out),
            1 => set_byte(rng, &mut out),
            2 => add_to_byte(rng, &mut out),
            3 => truncate(rng, &mut out),
            4 => delete_range(rng, &mut out),
            5 => insert_random(rng, &mut out),
            6 => duplicate_range(rng, &mut out),
            7 | 8 => tweak_field(rng, &mut out, seed, grammar),
            9 => splice(rng, &mut out, seeds),
            10 => overwrite_word(rng, &mut out, grammar),
            11 => replace_number(rng, &mut out),
            12 => insert_token(rng, &mut out, grammar),
            _ => edit_lines(rng, &mut out),
        }
    }
    out
}

fn flip_bit(rng: &mut impl Rng, out: &mut [u8]) {
    if !out.is_empty() {
        let i = rng.random_range(0..out.len());
        out[i] ^= 1 << rng.random_range(0..8);
    }
}

fn set_byte(rng: &mut impl Rng, out: &mut [u8]) {
    if !out.is_empty() {
        let i = rng.random_range(0..out.len());
        out[i] = if rng.random_bool(0.5) {
            *EDGE_BYTES.choose(rng).expect("non-empty")
        } else {
            rng.random()
        };
    }
}

fn add_to_byte(rng: &mut impl Rng, out: &mut [u8]) {
    if !out.is_empty() {
        let i = rng.random_range(0..out.len());
        let k = rng.random_range(1..=35);
        out[i] = if rng.random_bool(0.5) {
            out[i].wrapping_add(k)
        } else {
            out[i].wrapping_sub(k)
        };
    }
}

fn truncate(rng: &mut impl Rng, out: &mut Vec<u8>) {
    if !out.is_empty() {
        // Near the end more often: a torn write loses a tail.
        let keep = if rng.random_bool(0.5) {
            out.len().saturating_sub(rng.random_range(1..=8))
        } else {
            rng.random_range(0..out.len())
        };
        out.truncate(keep);
    }
}

fn delete_range(rng: &mut impl Rng, out: &mut Vec<u8>) {
    if out.len() > 1 {
        let a = rng.random_range(0..out.len());
        let n = rng.random_range(1..=(out.len() - a).min(64));
        out.drain(a..a + n);
    }
}

fn insert_random(rng: &mut impl Rng, out: &mut Vec<u8>) {
    let at = rng.random_range(0..=out.len());
    let n = rng.random_range(1..=16);
    let fill: u8 = rng.random();
    let bytes: Vec<u8> = (0..n)
        .map(|_| {
            if rng.random_bool(0.5) {
                fill
            } else {
                rng.random()
            }
        })
        .collect();
    out.splice(at..at, bytes);
}

fn duplicate_range(rng: &mut impl Rng, out: &mut Vec<u8>) {
    if !out.is_empty() {
        let a = rng.random_range(0..out.len());
        let n = rng.random_range(1..=(out.len() - a).min(256));
        let chunk = out[a..a + n].to_vec();
        let at = rng.random_range(0..=out.len());
        out.splice(at..at, chunk);
    }
}

/// A value worth putting in a length or count field of `width` bytes at `at`.
fn edge_value(rng: &mut impl Rng, out: &[u8], at: usize, width: u8, limits: &[u64]) -> u64 {
    let max = if width >= 8 {
        u64::MAX
    } else {
        (1u64 << (8 * width as u32)) - 1
    };
    let current = read_le(out, at, width);
    let following = out.len().saturating_sub(at + width as usize) as u64;
    let v = match rng.random_range(0..9) {
        0 => 0,
        1 => 1,
        2 => max,
        3 => max / 2 + 1,
        4 => following,
        5 => following.wrapping_add(1),
        6 => current.wrapping_add(rng.random_range(1..=8)),
        7 => current.wrapping_sub(rng.random_range(1..=8)),
        _ => match limits.choose(rng) {
            Some(&l) => l.wrapping_add(rng.random_range(0..=2)).wrapping_sub(1),
            None => rng.random(),
        },
    };
    v & max
}

fn read_le(out: &[u8], at: usize, width: u8) -> u64 {
    let mut v = 0u64;
    for k in (0..width as usize).rev() {
        v = v << 8 | *out.get(at + k).unwrap_or(&0) as u64;
    }
    v
}

fn write_le(out: &mut [u8], at: usize, width: u8, v: u64) {
    for k in 0..width as usize {
        if let Some(b) = out.get_mut(at + k) {
            *b = (v >> (8 * k)) as u8;
        }
    }
}

/// A structured mutation: one of the seed's known fields (when earlier mutations have not
/// shortened the input past it) set to an edge value.
fn tweak_field(rng: &mut impl Rng, out: &mut [u8], seed: &Seed, grammar: &Grammar) {
    let live: Vec<&Field> = seed
        .fields
        .iter()
        .filter(|f| f.at + f.width as usize <= out.len())
        .collect();
    match live.choose(rng) {
        Some(f) => {
            let v = edge_value(rng, out, f.at, f.width, grammar.limits);
            write_le(out, f.at, f.width, v);
        }
        None => overwrite_word(rng, out, grammar),
    }
}

/// An edge value written as a little-endian word anywhere (fields the seed does not know).
fn overwrite_word(rng: &mut impl Rng, out: &mut [u8], grammar: &Grammar) {
    let width = *[1u8, 2, 4, 8].choose(rng).expect("non-empty");
    if out.len() >= width as usize {
        let at = rng.random_range(0..=out.len() - width as usize);
        let v = edge_value(rng, out, at, width, grammar.limits);
        write_le(out, at, width, v);
    }
}

/// The start of this input and the end of another seed (or the other way round).
fn splice(rng: &mut impl Rng, out: &mut Vec<u8>, seeds: &[Seed]) {
    let Some(other) = seeds.choose(rng) else {
        return;
    };
    let cut = rng.random_range(0..=out.len());
    let from = rng.random_range(0..=other.bytes.len());
    out.truncate(cut);
    out.extend_from_slice(&other.bytes[from..]);
}

/// A run of digits (with sign, point and exponent) replaced by an edge number.
fn replace_number(rng: &mut impl Rng, out: &mut Vec<u8>) {
    let starts: Vec<usize> = (0..out.len())
        .filter(|&i| out[i].is_ascii_digit() && (i == 0 || !out[i - 1].is_ascii_alphanumeric()))
        .collect();
    let Some(&a) = starts.choose(rng) else {
        return insert_token_from(rng, out, EDGE_NUMBERS);
    };
    let mut b = a;
    while b < out.len() && (out[b].is_ascii_alphanumeric() || b".+-_".contains(&out[b])) {
        b += 1;
    }
    let a = if a > 0 && out[a - 1] == b'-' {
        a - 1
    } else {
        a
    };
    let n = EDGE_NUMBERS.choose(rng).expect("non-empty");
    out.splice(a..b, n.bytes());
}

fn insert_token(rng: &mut impl Rng, out: &mut Vec<u8>, grammar: &Grammar) {
    if rng.random_bool(0.3) {
        insert_token_from(rng, out, EDGE_NUMBERS);
    } else {
        insert_token_from(rng, out, grammar.dictionary);
    }
}

fn insert_token_from(rng: &mut impl Rng, out: &mut Vec<u8>, tokens: &[&str]) {
    let Some(token) = tokens.choose(rng) else {
        return;
    };
    // At a token boundary mostly, so the edit is a plausible document.
    let boundaries: Vec<usize> = (0..=out.len())
        .filter(|&i| i == 0 || i == out.len() || !out[i - 1].is_ascii_alphanumeric())
        .collect();
    let at = *boundaries.choose(rng).unwrap_or(&0);
    let repeat = if rng.random_bool(0.1) {
        rng.random_range(2..64)
    } else {
        1
    };
    out.splice(at..at, token.repeat(repeat).into_bytes());
}

/// A line duplicated, dropped, or two lines swapped.
fn edit_lines(rng: &mut impl Rng, out: &mut Vec<u8>) {
    let mut lines: Vec<Vec<u8>> = out.split(|&b| b == b'\n').map(<[u8]>::to_vec).collect();
    if lines.is_empty() {
        return;
    }
    let i = rng.random_range(0..lines.len());
    match rng.random_range(0..3) {
        0 => {
            let copies = if rng.random_bool(0.1) {
                rng.random_range(2..200)
            } else {
                1
            };
            for _ in 0..copies {
                let line = lines[i].clone();
                lines.insert(rng.random_range(0..=lines.len()), line);
            }
        }
        1 => {
            lines.remove(i);
        }
        _ => {
            let j = rng.random_range(0..lines.len());
            lines.swap(i, j);
        }
    }
    *out = lines.join(&b'\n');
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn fields_are_read_and_written_little_endian() {
        let mut b = vec![0u8; 6];
        write_le(&mut b, 1, 4, 0x0403_0201);
        assert_eq!(b, [0, 1, 2, 3, 4, 0]);
        assert_eq!(read_le(&b, 1, 4), 0x0403_0201);
        // A field cut short by an earlier truncation reads and writes what is there.
        write_le(&mut b, 4, 4, u64::MAX);
        assert_eq!(b, [0, 1, 2, 3, 0xff, 0xff]);
    }

    #[test]
    fn mutations_are_deterministic_and_change_the_input() {
        let seed = Seed {
            bytes: b"OPGQ\x01\x00 key = 12\nline two 3.5\n".to_vec(),
            fields: vec![Field { at: 4, width: 2 }],
        };
        let grammar = Grammar {
            limits: &[4096],
            dictionary: &["=", "["],
        };
        let run = |s: u64| {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(s);
            (0..200)
                .map(|_| mutate(&mut rng, &seed, std::slice::from_ref(&seed), &grammar))
                .collect::<Vec<_>>()
        };
        let a = run(7);
        assert_eq!(a, run(7));
        let changed = a.iter().filter(|m| **m != seed.bytes).count();
        assert!(
            changed > 150,
            "{changed} of 200 inputs differ from the seed"
        );
    }
}
