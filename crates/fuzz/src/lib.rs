//! Fuzzing on stable Rust: every parser and decoder that takes input from outside the
//! process (CDR messages from DDS, MCAP bags, policy manifests, track TOML, URDF) is fed
//! random and mutated inputs by `tests/fuzz.rs`; each must return a value or an error,
//! never panic, hang or abort.
//!
//! Inputs are valid samples (a message as the stack encodes it, a shipped file) mutated
//! by [`mutated`]: bit flips, bytes set to 0x00/0xff, truncation, insertion, a chunk
//! duplicated, a 4-byte field overwritten with a huge length. Mutating valid inputs goes
//! deeper than random bytes: most random bytes fail at the first header. Text formats
//! (TOML, URDF) get [`mutated_text`] too: a number becomes NaN, infinite, negative, huge
//! or zero, lines go missing, repeat or swap; byte mutations alone leave ~1% of such files
//! parseable, so the checks after the parser would go untested. proptest shrinks a failing
//! input to a small one.
//!
//! Budget: `LOCO_FUZZ_CASES` cases per target (default 300: the CI budget, seconds), from
//! `LOCO_FUZZ_SEED` ([`config`]); docs/ros.md ("Fuzzing") has the 10-minute offline runs:
//! `LOCO_FUZZ_SEED=random LOCO_FUZZ_CASES=N cargo test --release -p loco-fuzz --test fuzz -- --exact TARGET`.

use proptest::prelude::*;

/// Cases per target, from `LOCO_FUZZ_CASES`.
pub fn cases() -> u32 {
    std::env::var("LOCO_FUZZ_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(300)
}

/// The run's configuration: `cases()` cases from the seed `LOCO_FUZZ_SEED` (default 0, so a
/// CI failure reproduces; `LOCO_FUZZ_SEED=random` for a fresh exploration, as the
/// offline runs do), no persistence file (a finding becomes a regression test instead).
pub fn config() -> ProptestConfig {
    let rng_seed = match std::env::var("LOCO_FUZZ_SEED").as_deref() {
        Ok("random") => proptest::test_runner::RngSeed::Random,
        Ok(v) => proptest::test_runner::RngSeed::Fixed(v.parse().expect("LOCO_FUZZ_SEED: a number or 'random'")),
        Err(_) => proptest::test_runner::RngSeed::Fixed(0),
    };
    ProptestConfig { cases: cases(), failure_persistence: None, rng_seed, ..ProptestConfig::default() }
}

/// One mutation of a byte string.
#[derive(Clone, Debug)]
pub enum Mutation {
    FlipBit(usize, u8),
    Set(usize, u8),
    Truncate(usize),
    Insert(usize, Vec<u8>),
    Duplicate(usize, usize),
    /// A little-endian u32 at this offset becomes huge (a sequence or string length).
    HugeLength(usize, u32),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        (any::<usize>(), 0u8..8).prop_map(|(i, b)| Mutation::FlipBit(i, b)),
        (any::<usize>(), prop_oneof![Just(0u8), Just(0xff), any::<u8>()]).prop_map(|(i, v)| Mutation::Set(i, v)),
        any::<usize>().prop_map(Mutation::Truncate),
        (any::<usize>(), proptest::collection::vec(any::<u8>(), 1..16)).prop_map(|(i, v)| Mutation::Insert(i, v)),
        (any::<usize>(), 1usize..64).prop_map(|(i, n)| Mutation::Duplicate(i, n)),
        (any::<usize>(), prop_oneof![Just(u32::MAX), Just(0x7fff_ffff), Just(1 << 20), any::<u32>()])
            .prop_map(|(i, v)| Mutation::HugeLength(i, v)),
    ]
}

/// Apply mutations in order (offsets wrap around the current length).
pub fn apply(mut bytes: Vec<u8>, mutations: &[Mutation]) -> Vec<u8> {
    for m in mutations {
        let n = bytes.len();
        match m {
            _ if n == 0 => bytes.push(0),
            Mutation::FlipBit(i, b) => bytes[i % n] ^= 1 << b,
            Mutation::Set(i, v) => bytes[i % n] = *v,
            Mutation::Truncate(i) => bytes.truncate(i % n),
            Mutation::Insert(i, v) => {
                let at = i % (n + 1);
                bytes.splice(at..at, v.iter().copied());
            }
            Mutation::Duplicate(i, len) => {
                let at = i % n;
                let chunk: Vec<u8> = bytes[at..(at + len).min(n)].to_vec();
                bytes.splice(at..at, chunk);
            }
            Mutation::HugeLength(i, v) if n >= 4 => {
                let at = i % (n - 3);
                bytes[at..at + 4].copy_from_slice(&v.to_le_bytes());
            }
            Mutation::HugeLength(..) => {}
        }
    }
    bytes
}

/// Inputs for a target: one of `seeds` under 1-8 mutations, or (one case in eight) random
/// bytes of up to `max_random` bytes.
pub fn mutated(seeds: Vec<Vec<u8>>, max_random: usize) -> impl Strategy<Value = Vec<u8>> {
    let n = seeds.len();
    prop_oneof![
        7 => (0..n, proptest::collection::vec(mutation(), 1..8)).prop_map(move |(k, ms)| apply(seeds[k].clone(), &ms)),
        1 => proptest::collection::vec(any::<u8>(), 0..max_random),
    ]
}

/// One mutation of a text (TOML, XML): the edits that keep it parseable, so the checks
/// after the parser (ranges, sizes, counts) are reached.
#[derive(Clone, Debug)]
pub enum TextMutation {
    /// The k-th number literal becomes an extreme value.
    Number(usize, &'static str),
    DeleteLine(usize),
    DuplicateLine(usize),
    SwapLines(usize, usize),
}

/// Values a number may become: zero, negatives, huge, tiny, not a number, infinite, and
/// sizes past 32 bits.
const EXTREMES: [&str; 12] = ["0", "-1", "-0.5", "1e30", "-1e30", "1e-30", "nan", "inf", "-inf", "65536", "4294967296", "100000"];

fn text_mutation() -> impl Strategy<Value = TextMutation> {
    prop_oneof![
        4 => (any::<usize>(), proptest::sample::select(EXTREMES.to_vec())).prop_map(|(k, v)| TextMutation::Number(k, v)),
        1 => any::<usize>().prop_map(TextMutation::DeleteLine),
        1 => any::<usize>().prop_map(TextMutation::DuplicateLine),
        1 => (any::<usize>(), any::<usize>()).prop_map(|(a, b)| TextMutation::SwapLines(a, b)),
    ]
}

/// Byte ranges of the number literals of a text (`-?digits[.digits][e[-]digits]`).
fn numbers(t: &str) -> Vec<(usize, usize)> {
    let b = t.as_bytes();
    let mut out = vec![];
    let mut i = 0;
    while i < b.len() {
        let starts = b[i].is_ascii_digit() || (b[i] == b'-' && b.get(i + 1).is_some_and(|c| c.is_ascii_digit()));
        if starts && (i == 0 || !(b[i - 1].is_ascii_alphanumeric() || b[i - 1] == b'_')) {
            let s = i;
            i += 1;
            while i < b.len() && (b[i].is_ascii_digit() || b[i] == b'.' || b[i] == b'e' || (b[i] == b'-' && b[i - 1] == b'e')) {
                i += 1;
            }
            out.push((s, i));
        } else {
            i += 1;
        }
    }
    out
}

/// Apply text mutations in order (indices wrap around).
pub fn apply_text(mut t: String, mutations: &[TextMutation]) -> String {
    for m in mutations {
        match m {
            TextMutation::Number(k, v) => {
                let n = numbers(&t);
                if !n.is_empty() {
                    let (a, b) = n[k % n.len()];
                    t.replace_range(a..b, v);
                }
            }
            _ => {
                let mut lines: Vec<&str> = t.lines().collect();
                if lines.is_empty() {
                    continue;
                }
                let n = lines.len();
                match m {
                    TextMutation::DeleteLine(k) => {
                        lines.remove(k % n);
                    }
                    TextMutation::DuplicateLine(k) => lines.insert(k % n, lines[k % n]),
                    TextMutation::SwapLines(a, b) => lines.swap(a % n, b % n),
                    TextMutation::Number(..) => unreachable!(),
                }
                t = lines.join("\n");
            }
        }
    }
    t
}

/// Texts for a target: `seed` under 1-6 text edits (most cases), or its bytes mutated and
/// read back lossily (the rest).
pub fn mutated_text(seed: String) -> impl Strategy<Value = String> {
    let bytes = seed.clone().into_bytes();
    prop_oneof![
        3 => proptest::collection::vec(text_mutation(), 1..6).prop_map(move |ms| apply_text(seed.clone(), &ms)),
        1 => mutated(vec![bytes], 1024).prop_map(|b| String::from_utf8_lossy(&b).into_owned()),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mutations_stay_in_bounds_on_tiny_inputs() {
        for seed in [vec![], vec![1], vec![1, 2, 3]] {
            let out = apply(
                seed,
                &[
                    Mutation::HugeLength(7, u32::MAX),
                    Mutation::Truncate(5),
                    Mutation::Duplicate(9, 40),
                    Mutation::FlipBit(3, 7),
                    Mutation::Insert(100, vec![9]),
                ],
            );
            assert!(!out.is_empty());
        }
        assert_eq!(apply(vec![0, 0, 0, 0, 0], &[Mutation::HugeLength(1, 0x0102_0304)]), vec![0, 4, 3, 2, 1]);
    }

    #[test]
    fn text_edits_hit_numbers_and_lines() {
        let t = "a = 1.5\nb = [-2, 3e-4]\nname_2 = \"x\"".to_string();
        assert_eq!(numbers(&t).len(), 3, "the 2 of name_2 is not a number");
        assert_eq!(apply_text(t.clone(), &[TextMutation::Number(1, "nan")]), "a = 1.5\nb = [nan, 3e-4]\nname_2 = \"x\"");
        assert_eq!(apply_text(t.clone(), &[TextMutation::DeleteLine(0), TextMutation::SwapLines(0, 1)]), "name_2 = \"x\"\nb = [-2, 3e-4]");
    }
}
