//! Seeded corruptions of raw input files, shared by the fuzz tests of every reader.
#![allow(dead_code)]
use rand::RngExt;
use rand_chacha::ChaCha8Rng;

/// One seeded corruption of `bytes`: a truncation, random bytes overwritten, a hostile token
/// spliced in (huge numbers, NaN, inf, an empty field, a malformed number), every comma turned
/// into a semicolon (a wrong delimiter), the text re-encoded as UTF-16 (a wrong encoding), the
/// header line only, two lines swapped, or random bytes inserted.
pub fn corrupt(rng: &mut ChaCha8Rng, bytes: &[u8]) -> Vec<u8> {
    let mut b = bytes.to_vec();
    let at = |rng: &mut ChaCha8Rng, len: usize| rng.random_range(0..len.max(1));
    match rng.random_range(0..9) {
        0 => b.truncate(at(rng, b.len())),
        1 => {
            for _ in 0..rng.random_range(1..8) {
                let i = at(rng, b.len());
                if i < b.len() {
                    b[i] = rng.random();
                }
            }
        }
        2 | 3 => {
            let token: &[u8] = [
                &b"1e308"[..],
                b"-1e309",
                b"NaN",
                b"inf",
                b"-inf",
                b"99999999999999999999",
                b"",
                b"1.2.3",
            ][rng.random_range(0..8)];
            let i = at(rng, b.len());
            let end = (i + rng.random_range(1..6)).min(b.len());
            b.splice(i..end, token.iter().copied());
        }
        4 => {
            b = b
                .iter()
                .map(|&c| if c == b',' { b';' } else { c })
                .collect()
        }
        5 => {
            let text = String::from_utf8_lossy(&b).into_owned();
            b = text.encode_utf16().flat_map(|u| u.to_le_bytes()).collect();
        }
        6 => {
            let first = b
                .iter()
                .position(|&c| c == b'\n')
                .map_or(b.len(), |p| p + 1);
            b.truncate(first);
        }
        7 => {
            // Swap two lines.
            let mut lines: Vec<&[u8]> = b.split(|&c| c == b'\n').collect();
            let (i, j) = (at(rng, lines.len()), at(rng, lines.len()));
            lines.swap(i, j);
            b = lines.join(&b'\n');
        }
        _ => {
            let extra: Vec<u8> = (0..rng.random_range(1..64)).map(|_| rng.random()).collect();
            let i = at(rng, b.len());
            b.splice(i..i, extra);
        }
    }
    b
}
