//! Reproducible random streams: one ChaCha8 stream per (environment, role), all from one seed.
//!
//! Floats are made from raw 64-bit words here rather than through `rand`'s distributions, so
//! results depend only on ChaCha8's output, which is fixed by its specification.

use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{Rng, SeedableRng};

#[derive(Debug, Clone, PartialEq)]
pub struct Stream(ChaCha8Rng);

/// The saved position of a stream (for checkpoints).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct StreamState {
    pub seed: u64,
    pub stream: u64,
    pub word_pos: u128,
}

impl Stream {
    pub fn new(seed: u64, stream: u64) -> Stream {
        let mut r = ChaCha8Rng::seed_from_u64(seed);
        r.set_stream(stream);
        Stream(r)
    }

    /// Stream ids: environment `e`'s dynamics use `e << 8`, its agent `i` uses `(e << 8) | (i + 1)`.
    pub fn for_env(seed: u64, env: usize) -> Stream {
        Stream::new(seed, (env as u64) << 8)
    }
    pub fn for_agent(seed: u64, env: usize, agent: usize) -> Stream {
        Stream::new(seed, ((env as u64) << 8) | (agent as u64 + 1))
    }

    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.0.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform integer in 0..n (n > 0), without modulo bias.
    pub fn below(&mut self, n: usize) -> usize {
        let n = n as u64;
        let zone = u64::MAX - (u64::MAX % n);
        loop {
            let v = self.0.next_u64();
            if v < zone {
                return (v % n) as usize;
            }
        }
    }

    pub fn state(&self, seed: u64) -> StreamState {
        StreamState {
            seed,
            stream: self.0.get_stream(),
            word_pos: self.0.get_word_pos(),
        }
    }

    pub fn restore(s: &StreamState) -> Stream {
        let mut r = Stream::new(s.seed, s.stream);
        r.0.set_word_pos(s.word_pos);
        r
    }
}
