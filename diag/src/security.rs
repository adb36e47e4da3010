//! 0x27 SecurityAccess: seed and key, the attempt counter and the delay timer, and their
//! persisted form (the counter survives a restart, so a restart does not buy new attempts).
//!
//! The key is the first `key_length` bytes of HMAC-SHA256(secret, seed) (RFC 2104 over
//! FIPS 180-4, from the `hmac` and `sha2` crates); the secret is the ECU's key file.

use hmac::{Hmac, Mac};
use sha2::Sha256;

use crate::description::{crc32, Description, SecurityLevel};

/// What a level's state says about a request at a given time.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
struct LevelState {
    /// Wrong keys since the last good one (or since the delay ran out).
    attempts: u8,
    /// The delay timer runs until then [us, the server's clock].
    delay_until_us: Option<u64>,
    /// The seed last sent, awaiting its key.
    seed: Option<Vec<u8>>,
}

/// The outcome of a sendKey.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KeyVerdict {
    /// The level is unlocked.
    Unlocked,
    /// Wrong key, attempts left (0x35 invalidKey).
    Invalid,
    /// Wrong key, the last attempt: the delay timer started (0x36 exceededNumberOfAttempts).
    Exceeded,
}

/// The key for `seed` under `secret`: HMAC-SHA256, truncated to `len` bytes (at most 32).
pub fn key_for(secret: &[u8], seed: &[u8], len: usize) -> Vec<u8> {
    let mut mac = Hmac::<Sha256>::new_from_slice(secret).expect("HMAC takes a key of any length");
    mac.update(seed);
    let full = mac.finalize().into_bytes();
    full[..len.min(full.len())].to_vec()
}

/// Equal without an early exit on the first differing byte.
fn same(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

const MAGIC: &[u8; 4] = b"SEC1";

/// The security state of every level of a description.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Security {
    levels: Vec<LevelState>,
    /// Index of the unlocked level.
    unlocked: Option<usize>,
    dirty: bool,
}

impl Security {
    /// Every level locked, no attempt used.
    pub fn new(desc: &Description) -> Self {
        Self {
            levels: vec![LevelState::default(); desc.security_levels.len()],
            unlocked: None,
            dirty: false,
        }
    }

    /// Restored from [`Security::to_bytes`] at `now_us`: a level whose attempts were used up
    /// starts its delay timer again. A damaged or foreign record counts as every attempt used
    /// (the safe reading of a file that cannot be trusted); the `bool` says it was damaged.
    pub fn from_bytes(desc: &Description, bytes: &[u8], now_us: u64) -> (Self, bool) {
        let mut s = Self::new(desc);
        let n = desc.security_levels.len();
        let ok = bytes.len() == 4 + 1 + n + 4
            && &bytes[..4] == MAGIC
            && usize::from(bytes[4]) == n
            && crc32(&bytes[..5 + n]).to_le_bytes() == bytes[5 + n..];
        for (i, (st, level)) in s.levels.iter_mut().zip(&desc.security_levels).enumerate() {
            st.attempts = if ok {
                bytes[5 + i].min(level.max_attempts)
            } else {
                level.max_attempts
            };
            if st.attempts >= level.max_attempts {
                st.delay_until_us = Some(now_us + u64::from(level.delay_ms) * 1000);
            }
        }
        (s, !ok)
    }

    /// The persisted form: the attempt counters, with a CRC-32.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut b = MAGIC.to_vec();
        b.push(self.levels.len() as u8); // at most 33 levels (odd sub-functions 0x01..=0x41)
        b.extend(self.levels.iter().map(|l| l.attempts));
        let c = crc32(&b);
        b.extend_from_slice(&c.to_le_bytes());
        b
    }

    /// Attempt counters changed since the last call (the shell persists them).
    pub fn take_dirty(&mut self) -> bool {
        std::mem::take(&mut self.dirty)
    }

    /// The level `index` is unlocked.
    pub fn is_unlocked(&self, index: usize) -> bool {
        self.unlocked == Some(index)
    }

    /// Locks every level and forgets the seeds (session change, S3 timeout, reset).
    pub fn lock(&mut self) {
        self.unlocked = None;
        for l in &mut self.levels {
            l.seed = None;
        }
    }

    /// Whether `index`'s delay timer runs at `now_us`; one that ran out leaves one attempt.
    pub fn delay_active(&mut self, index: usize, level: &SecurityLevel, now_us: u64) -> bool {
        let st = &mut self.levels[index];
        match st.delay_until_us {
            Some(t) if now_us < t => true,
            Some(_) => {
                st.delay_until_us = None;
                st.attempts = level.max_attempts.saturating_sub(1);
                self.dirty = true;
                false
            }
            None => false,
        }
    }

    /// Keeps `seed` as the one sent for `index`; an unlocked level sends zeros instead.
    pub fn remember_seed(&mut self, index: usize, seed: Vec<u8>) {
        self.levels[index].seed = Some(seed);
    }

    /// The seed awaiting a key for `index`.
    pub fn seed(&self, index: usize) -> Option<&[u8]> {
        self.levels[index].seed.as_deref()
    }

    /// Judges `key` against the seed sent for `index` (the caller checked there is one); the
    /// seed is used up either way.
    pub fn send_key(
        &mut self,
        index: usize,
        level: &SecurityLevel,
        secret: &[u8],
        key: &[u8],
        now_us: u64,
    ) -> KeyVerdict {
        let st = &mut self.levels[index];
        let Some(seed) = st.seed.take() else {
            return KeyVerdict::Invalid;
        };
        if same(&key_for(secret, &seed, level.key_length), key) {
            if st.attempts != 0 {
                self.dirty = true;
            }
            st.attempts = 0;
            self.unlocked = Some(index);
            return KeyVerdict::Unlocked;
        }
        st.attempts = st.attempts.saturating_add(1);
        self.dirty = true;
        if st.attempts >= level.max_attempts {
            st.delay_until_us = Some(now_us + u64::from(level.delay_ms) * 1000);
            KeyVerdict::Exceeded
        } else {
            KeyVerdict::Invalid
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_key_is_truncated_hmac_sha256_of_the_seed() {
        // RFC 4231 test case 2: key "Jefe", data "what do ya want for nothing?"
        let k = key_for(b"Jefe", b"what do ya want for nothing?", 4);
        assert_eq!(k, [0x5b, 0xdc, 0xc1, 0x46]);
    }

    #[test]
    fn used_up_attempts_survive_a_restart_and_a_damaged_record_counts_as_used_up() {
        let d = Description::shipped().unwrap();
        let level = &d.security_levels[0];
        let mut s = Security::new(&d);
        for k in 0..level.max_attempts {
            s.remember_seed(0, vec![1; level.seed_length]);
            let v = s.send_key(0, level, b"secret", &[0; 16], 0);
            let last = k + 1 == level.max_attempts;
            assert_eq!(
                v,
                if last {
                    KeyVerdict::Exceeded
                } else {
                    KeyVerdict::Invalid
                }
            );
        }
        assert!(s.take_dirty());
        let (mut r, damaged) = Security::from_bytes(&d, &s.to_bytes(), 5_000_000);
        assert!(!damaged);
        assert!(r.delay_active(0, level, 5_000_000 + u64::from(level.delay_ms) * 1000 - 1));
        assert!(!r.delay_active(0, level, 5_000_000 + u64::from(level.delay_ms) * 1000));
        let mut bytes = s.to_bytes();
        bytes[5] ^= 1;
        let (mut r, damaged) = Security::from_bytes(&d, &bytes, 0);
        assert!(damaged && r.delay_active(0, level, 1));
        let (mut r, damaged) = Security::from_bytes(&d, &[], 0);
        assert!(damaged && r.delay_active(0, level, 1));
        r.lock();
    }
}
