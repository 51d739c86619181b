//! The readers of every input a person gives, on the corpus in `tests/corpus/` (files named
//! `bad-*` must be refused, the others read) and on mutations of it: never a panic.
use super::*;

fn corpus(kind: &str) -> Vec<(String, Vec<u8>)> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/corpus")
        .join(kind);
    let mut v: Vec<(String, Vec<u8>)> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| {
            let p = e.unwrap().path();
            (
                p.file_name().unwrap().to_string_lossy().into_owned(),
                std::fs::read(&p).unwrap(),
            )
        })
        .collect();
    v.sort();
    assert!(!v.is_empty(), "empty corpus {kind}");
    v
}

/// Ok(()) when the reader accepted the input, Err(message) when it refused it.
fn read(kind: &str, bytes: &[u8]) -> Result<(), String> {
    let text = || String::from_utf8_lossy(bytes).into_owned();
    match kind {
        "map" => Map::parse(&text(), Path::new("f.map"))
            .map(|_| ())
            .map_err(|e| e.to_string()),
        "pomdp" => Pomdp::parse(&text(), Path::new("f.POMDP"))
            .map(|_| ())
            .map_err(|e| e.to_string()),
        "config" => Config::from_text(Some(&text()), "f.toml", &[])
            .map(|_| ())
            .map_err(|e| e.to_string()),
        "checkpoint" => caql::checkpoint::decode(bytes, Path::new("f.bin"))
            .map(|_| ())
            .map_err(|e| e.to_string()),
        _ => unreachable!(),
    }
}

const KINDS: [&str; 4] = ["map", "pomdp", "config", "checkpoint"];

#[test]
fn the_corpus_is_read_or_refused_as_named() {
    for kind in KINDS {
        for (name, bytes) in corpus(kind) {
            let r = read(kind, &bytes);
            if name.starts_with("bad-") {
                let msg = r.expect_err(&format!("{kind}/{name} was accepted"));
                assert!(
                    !msg.contains('\n'),
                    "{kind}/{name}: a one-line message: {msg}"
                );
            } else {
                r.unwrap_or_else(|e| panic!("{kind}/{name} refused: {e}"));
            }
        }
    }
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(400))]
    #[test]
    fn mutations_of_the_corpus_never_panic(
        kind in 0usize..4,
        pick in 0usize..64,
        edits in proptest::collection::vec((0usize..1 << 20, proptest::num::u8::ANY, 0u8..4), 1..8),
    ) {
        let files = corpus(KINDS[kind]);
        let mut b = files[pick % files.len()].1.clone();
        for (pos, byte, op) in edits {
            let at = if b.is_empty() { 0 } else { pos % b.len() };
            match op {
                0 if !b.is_empty() => b[at] = byte,
                1 => b.insert(at, byte),
                2 if !b.is_empty() => { b.remove(at); }
                _ => b.truncate(at),
            }
        }
        // Half the time, re-seal a checkpoint so the reader gets past its checksum.
        if KINDS[kind] == "checkpoint" && pick % 2 == 0 && b.len() > 8 {
            let n = b.len() - 8;
            let sum = b[..n].iter().fold(0xcbf29ce484222325u64, |h, &x| (h ^ x as u64).wrapping_mul(0x100000001b3));
            b[n..].copy_from_slice(&sum.to_le_bytes());
        }
        let _ = read(KINDS[kind], &b);
    }
}
