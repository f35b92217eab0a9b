//! NumPy's default random generator, reproduced so that a seed gives the same episode here as
//! in Gymnasium: `gymnasium.utils.seeding.np_random(seed)` builds
//! `Generator(PCG64(SeedSequence(seed)))`, and the walker draws its terrain, clouds and initial
//! push from it (docs/env-fidelity.md lists the draws in order).
//!
//! Written from the published algorithms: M. E. O'Neill, "PCG: A Family of Simple Fast
//! Space-Efficient Statistically Good Algorithms for Random Number Generation" (2014) for the
//! 128-bit LCG with the XSL-RR output; O'Neill's `seed_seq` replacement ("Developing a
//! seed_seq Alternative", 2015), which NumPy documents as the basis of `SeedSequence`; and
//! NumPy's documentation of `Generator.random`, `uniform` and `integers` (53-bit doubles,
//! Lemire's nearly divisionless bounded integers on a buffered 32-bit stream). The recorded
//! draws in `common/data/gym-reference/terrains.json` hold it to NumPy 2.4 bit for bit.

/// The 128-bit LCG multiplier of PCG64 (the PCG paper's default for 128-bit state).
const PCG_MULTIPLIER: u128 = 0x2360_ED05_1FC6_5DA4_4385_DF64_9FCC_F645;

/// SeedSequence's hashing constants (O'Neill's seed_seq alternative, as NumPy uses them).
const INIT_A: u32 = 0x43b0_d7e5;
const MULT_A: u32 = 0x931e_8875;
const INIT_B: u32 = 0x8b51_f9dd;
const MULT_B: u32 = 0x58f3_8ded;
const MIX_MULT_L: u32 = 0xca01_f9dd;
const MIX_MULT_R: u32 = 0x4973_f715;
const XSHIFT: u32 = 16;
/// Words in SeedSequence's entropy pool.
const POOL_SIZE: usize = 4;

/// NumPy's `SeedSequence` for an integer seed without spawn key: the seed's entropy hashed
/// into a pool of four 32-bit words, from which any number of state words are drawn.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SeedSequence {
    pool: [u32; POOL_SIZE],
}

impl SeedSequence {
    /// The sequence of an integer seed (NumPy splits it into little-endian 32-bit words).
    pub fn new(seed: u64) -> SeedSequence {
        let entropy: Vec<u32> = if seed >> 32 == 0 {
            vec![seed as u32]
        } else {
            vec![seed as u32, (seed >> 32) as u32]
        };
        let mut hash_const = INIT_A;
        let mut hashmix = |value: u32| {
            let mut v = value ^ hash_const;
            hash_const = hash_const.wrapping_mul(MULT_A);
            v = v.wrapping_mul(hash_const);
            v ^ (v >> XSHIFT)
        };
        let mix = |x: u32, y: u32| {
            let r = MIX_MULT_L
                .wrapping_mul(x)
                .wrapping_sub(MIX_MULT_R.wrapping_mul(y));
            r ^ (r >> XSHIFT)
        };
        let mut pool = [0u32; POOL_SIZE];
        for (i, word) in pool.iter_mut().enumerate() {
            *word = hashmix(entropy.get(i).copied().unwrap_or(0));
        }
        for src in 0..POOL_SIZE {
            for dst in 0..POOL_SIZE {
                if src != dst {
                    let hashed = hashmix(pool[src]);
                    pool[dst] = mix(pool[dst], hashed);
                }
            }
        }
        // Entropy beyond the pool size is mixed in afterwards; a u64 seed never has any.
        SeedSequence { pool }
    }

    /// `generate_state(n, np.uint64)`: `n` 64-bit words, each two 32-bit outputs, low first.
    pub fn generate_state_u64(&self, n: usize) -> Vec<u64> {
        let mut hash_const = INIT_B;
        let words: Vec<u32> = (0..2 * n)
            .map(|i| {
                let mut v = self.pool[i % POOL_SIZE] ^ hash_const;
                hash_const = hash_const.wrapping_mul(MULT_B);
                v = v.wrapping_mul(hash_const);
                v ^ (v >> XSHIFT)
            })
            .collect();
        words
            .chunks(2)
            .map(|w| u64::from(w[0]) | (u64::from(w[1]) << 32))
            .collect()
    }
}

/// NumPy's `PCG64` bit generator: a 128-bit LCG with the XSL-RR output, plus the one-word
/// buffer through which NumPy serves 32-bit draws from 64-bit outputs.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Pcg64 {
    state: u128,
    increment: u128,
    /// The upper half of the last 64-bit output, when a 32-bit draw left it unused.
    buffered_u32: Option<u32>,
}

impl Pcg64 {
    /// Seeded as `PCG64(SeedSequence(seed))`: four state words, the first two the initial
    /// state (high word first), the last two the stream.
    pub fn from_seed_sequence(seq: &SeedSequence) -> Pcg64 {
        let w = seq.generate_state_u64(4);
        let init_state = (u128::from(w[0]) << 64) | u128::from(w[1]);
        let init_seq = (u128::from(w[2]) << 64) | u128::from(w[3]);
        let mut rng = Pcg64 {
            state: 0,
            increment: (init_seq << 1) | 1,
            buffered_u32: None,
        };
        rng.advance();
        rng.state = rng.state.wrapping_add(init_state);
        rng.advance();
        rng
    }

    fn advance(&mut self) {
        self.state = self
            .state
            .wrapping_mul(PCG_MULTIPLIER)
            .wrapping_add(self.increment);
    }

    /// The next 64-bit output (`random_raw`): advance, then XSL-RR of the new state.
    pub fn next_u64(&mut self) -> u64 {
        self.advance();
        let folded = ((self.state >> 64) as u64) ^ (self.state as u64);
        folded.rotate_right((self.state >> 122) as u32)
    }

    /// The next 32-bit output: the low half of a fresh 64-bit output, or the high half left
    /// over from the previous 32-bit draw.
    pub fn next_u32(&mut self) -> u32 {
        if let Some(high) = self.buffered_u32.take() {
            return high;
        }
        let v = self.next_u64();
        self.buffered_u32 = Some((v >> 32) as u32);
        v as u32
    }

    /// A double in [0, 1) from the top 53 bits of a 64-bit output.
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / 9_007_199_254_740_992.0)
    }
}

/// NumPy's `Generator` over [`Pcg64`], with the methods the walker calls.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NpRandom {
    bits: Pcg64,
}

impl NpRandom {
    /// `gymnasium.utils.seeding.np_random(seed)`.
    pub fn from_seed(seed: u64) -> NpRandom {
        NpRandom {
            bits: Pcg64::from_seed_sequence(&SeedSequence::new(seed)),
        }
    }

    /// `random()`: a double in [0, 1).
    pub fn random(&mut self) -> f64 {
        self.bits.next_f64()
    }

    /// `uniform(low, high)`: `low + (high - low) * random()`.
    pub fn uniform(&mut self, low: f64, high: f64) -> f64 {
        low + (high - low) * self.bits.next_f64()
    }

    /// `integers(low, high)` (int64, `high` excluded). A range of one value consumes no draw;
    /// ranges up to 2^32 values use Lemire's method on 32-bit draws, larger ones on 64-bit
    /// draws.
    ///
    /// # Panics
    /// If `high <= low`, which NumPy refuses too.
    pub fn integers(&mut self, low: i64, high: i64) -> i64 {
        assert!(high > low, "integers({low}, {high}): empty range");
        let span = (high - low - 1) as u64;
        let offset = if span == 0 {
            0
        } else if span < u64::from(u32::MAX) {
            u64::from(self.bounded_u32(span as u32))
        } else if span == u64::from(u32::MAX) {
            u64::from(self.bits.next_u32())
        } else if span == u64::MAX {
            self.bits.next_u64()
        } else {
            self.bounded_u64(span)
        };
        low.wrapping_add(offset as i64)
    }

    /// Lemire's bounded draw in `[0, span]` from 32-bit outputs.
    fn bounded_u32(&mut self, span: u32) -> u32 {
        let excl = span + 1;
        let mut m = u64::from(self.bits.next_u32()) * u64::from(excl);
        let mut leftover = m as u32;
        if leftover < excl {
            let threshold = (u32::MAX - span) % excl;
            while leftover < threshold {
                m = u64::from(self.bits.next_u32()) * u64::from(excl);
                leftover = m as u32;
            }
        }
        (m >> 32) as u32
    }

    /// Lemire's bounded draw in `[0, span]` from 64-bit outputs.
    fn bounded_u64(&mut self, span: u64) -> u64 {
        let excl = span + 1;
        let mut m = u128::from(self.bits.next_u64()) * u128::from(excl);
        let mut leftover = m as u64;
        if leftover < excl {
            let threshold = (u64::MAX - span) % excl;
            while leftover < threshold {
                m = u128::from(self.bits.next_u64()) * u128::from(excl);
                leftover = m as u64;
            }
        }
        (m >> 64) as u64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `np.random.SeedSequence(s).generate_state(4, np.uint64)` and
    /// `np.random.PCG64(np.random.SeedSequence(s)).random_raw(3)`, from NumPy 2.4
    /// (recorded by tools/gym-reference/record.py into rng_vectors.json).
    #[test]
    fn seed_sequence_and_raw_outputs_match_numpy() {
        let text = include_str!("../../data/gym-reference/rng_vectors.json");
        let vectors: serde_json::Value = serde_json::from_str(text).expect("json");
        let vectors = vectors["vectors"].as_array().expect("vectors");
        assert!(vectors.len() >= 5);
        for v in vectors {
            let seed: u64 = v["seed"].as_str().expect("seed").parse().expect("u64");
            let words = |key: &str| -> Vec<u64> {
                v[key]
                    .as_array()
                    .expect(key)
                    .iter()
                    .map(|w| w.as_str().expect("word").parse().expect("u64"))
                    .collect()
            };
            let seq = SeedSequence::new(seed);
            assert_eq!(seq.generate_state_u64(4), words("state"), "seed {seed}");
            let mut bits = Pcg64::from_seed_sequence(&seq);
            let raw: Vec<u64> = (0..3).map(|_| bits.next_u64()).collect();
            assert_eq!(raw, words("raw"), "seed {seed}");
        }
    }

    #[test]
    fn a_one_value_range_consumes_no_draw() {
        let mut a = NpRandom::from_seed(3);
        let mut b = a.clone();
        assert_eq!(a.integers(4, 5), 4);
        assert_eq!(a.random(), b.random());
    }

    #[test]
    fn bounded_integers_stay_in_range() {
        let mut rng = NpRandom::from_seed(7);
        for _ in 0..10_000 {
            assert!((3..5).contains(&rng.integers(3, 5)));
            assert!((-7..1_000_000_000_000).contains(&rng.integers(-7, 1_000_000_000_000)));
            assert!((0.0..1.0).contains(&rng.random()));
            let u = rng.uniform(-5.0, 5.0);
            assert!((-5.0..5.0).contains(&u));
        }
    }
}
