//! The versioned policy bundle: weights plus normalisation statistics, as one byte blob that
//! the learner ships to actors and writes to checkpoints.
//!
//! Format (all little-endian):
//!
//! ```text
//! magic        8 bytes  "STRIDEPB"
//! format       u32      1 or 2 (BUNDLE_FORMAT)
//! version      u64      policy version (the learner's update counter)
//! obs_dim      u32      network input width (obs_stack × the env's observation width)
//! act_dim      u32
//! n_hidden     u32, then n_hidden × u32 hidden widths
//! [format 2]   u32 obs_stack, u32 action_repeat
//! n_tensors    u32, then per tensor: u16 name length, UTF-8 name, u32 rank, rank × u32 dims
//! n_params     u64, then n_params × f32 parameters in layout order
//! flags        u8       bit 0: observation statistics follow; bit 1: return statistics follow
//! [obs]        f32 clip, f32 epsilon, f64 count, obs_dim × f64 mean, obs_dim × f64 variance
//! [return]     f64 count, f64 mean, f64 variance
//! ```
//!
//! The tensor table makes a blob readable without this code (e.g. from Python); on decoding it
//! must equal the layout the spec implies. Statistics are f64 so merged counts stay exact.
//!
//! A policy with `obs_stack` and `action_repeat` both 1 is written in format 1, which has
//! neither field; format 1 reads as 1 and 1. Any other policy is written in format 2.

use super::actor_critic::{ActorCritic, PolicySpec};
use super::normalize::{ObsNormalizer, RunningMeanStd};
use crate::error::Error;

/// The bundle's magic bytes.
pub const BUNDLE_MAGIC: &[u8; 8] = b"STRIDEPB";
/// The newest byte format version, written for a policy that stacks observations or repeats
/// actions; format 1 (without those fields) is written otherwise, and both are read.
pub const BUNDLE_FORMAT: u32 = 2;

/// Everything an actor or an evaluator needs to act like the learner's current policy.
#[derive(Clone, Debug, PartialEq)]
pub struct PolicyBundle {
    /// Monotonic policy version; actors tag rollouts with it so the learner can measure lag.
    pub version: u64,
    /// The actor-critic weights.
    pub policy: ActorCritic,
    /// Observation normalisation, if enabled.
    pub obs_norm: Option<ObsNormalizer>,
    /// Statistics of the discounted return used for reward scaling, if enabled.
    pub return_stats: Option<RunningMeanStd>,
}

struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], Error> {
        let end = self
            .pos
            .checked_add(n)
            .filter(|&e| e <= self.buf.len())
            .ok_or_else(|| {
                Error::BadBundle(format!(
                    "truncated while reading {what} at byte {}",
                    self.pos
                ))
            })?;
        let s = &self.buf[self.pos..end];
        self.pos = end;
        Ok(s)
    }

    fn array<const N: usize>(&mut self, what: &str) -> Result<[u8; N], Error> {
        let mut a = [0u8; N];
        a.copy_from_slice(self.take(N, what)?);
        Ok(a)
    }

    fn u8(&mut self, what: &str) -> Result<u8, Error> {
        Ok(self.array::<1>(what)?[0])
    }
    fn u16(&mut self, what: &str) -> Result<u16, Error> {
        Ok(u16::from_le_bytes(self.array(what)?))
    }
    fn u32(&mut self, what: &str) -> Result<u32, Error> {
        Ok(u32::from_le_bytes(self.array(what)?))
    }
    fn usize32(&mut self, what: &str) -> Result<usize, Error> {
        usize::try_from(self.u32(what)?)
            .map_err(|_| Error::BadBundle(format!("{what} does not fit usize")))
    }
    fn u64(&mut self, what: &str) -> Result<u64, Error> {
        Ok(u64::from_le_bytes(self.array(what)?))
    }
    fn f32(&mut self, what: &str) -> Result<f32, Error> {
        Ok(f32::from_le_bytes(self.array(what)?))
    }
    fn f64(&mut self, what: &str) -> Result<f64, Error> {
        Ok(f64::from_le_bytes(self.array(what)?))
    }
    fn f64s(&mut self, n: usize, what: &str) -> Result<Vec<f64>, Error> {
        (0..n).map(|_| self.f64(what)).collect()
    }
}

fn put_u32(out: &mut Vec<u8>, v: usize) {
    // Widths and counts in a policy are far below u32::MAX; saturate rather than wrap so a
    // nonsensical value fails the layout check on decoding instead of aliasing a valid one.
    out.extend_from_slice(&u32::try_from(v).unwrap_or(u32::MAX).to_le_bytes());
}

impl PolicyBundle {
    /// Encodes the bundle in the format described in the module docs.
    pub fn to_bytes(&self) -> Vec<u8> {
        let spec = self.policy.spec();
        let mut out = Vec::with_capacity(64 + self.policy.num_params() * 4);
        out.extend_from_slice(BUNDLE_MAGIC);
        let wrapped = (spec.obs_stack, spec.action_repeat) != (1, 1);
        let format: u32 = if wrapped { BUNDLE_FORMAT } else { 1 };
        out.extend_from_slice(&format.to_le_bytes());
        out.extend_from_slice(&self.version.to_le_bytes());
        put_u32(&mut out, spec.obs_dim);
        put_u32(&mut out, spec.act_dim);
        put_u32(&mut out, spec.hidden.len());
        for &h in &spec.hidden {
            put_u32(&mut out, h);
        }
        if wrapped {
            put_u32(&mut out, spec.obs_stack);
            put_u32(&mut out, spec.action_repeat);
        }
        let entries = self.policy.layout().entries();
        put_u32(&mut out, entries.len());
        for e in entries {
            let name = e.name.as_bytes();
            out.extend_from_slice(&u16::try_from(name.len()).unwrap_or(u16::MAX).to_le_bytes());
            out.extend_from_slice(name);
            put_u32(&mut out, e.shape.len());
            for &d in &e.shape {
                put_u32(&mut out, d);
            }
        }
        out.extend_from_slice(&(self.policy.num_params() as u64).to_le_bytes());
        for p in self.policy.params() {
            out.extend_from_slice(&p.to_le_bytes());
        }
        let flags =
            u8::from(self.obs_norm.is_some()) | (u8::from(self.return_stats.is_some()) << 1);
        out.push(flags);
        if let Some(n) = &self.obs_norm {
            out.extend_from_slice(&n.clip().to_le_bytes());
            out.extend_from_slice(&n.epsilon().to_le_bytes());
            let s = n.stats();
            out.extend_from_slice(&s.count().to_le_bytes());
            for m in s.mean() {
                out.extend_from_slice(&m.to_le_bytes());
            }
            for v in s.var() {
                out.extend_from_slice(&v.to_le_bytes());
            }
        }
        if let Some(s) = &self.return_stats {
            out.extend_from_slice(&s.count().to_le_bytes());
            out.extend_from_slice(&s.mean()[0].to_le_bytes());
            out.extend_from_slice(&s.var()[0].to_le_bytes());
        }
        out
    }

    /// Decodes a bundle, rejecting a wrong magic or format, a tensor table that disagrees
    /// with the spec, truncation and trailing bytes.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, Error> {
        let mut r = Reader { buf: bytes, pos: 0 };
        if r.take(8, "magic")? != BUNDLE_MAGIC {
            return Err(Error::BadBundle(
                "not a stride policy bundle (bad magic)".into(),
            ));
        }
        let format = r.u32("format")?;
        if !(1..=BUNDLE_FORMAT).contains(&format) {
            return Err(Error::BadBundle(format!(
                "format {format} is not one of the supported 1..={BUNDLE_FORMAT}"
            )));
        }
        let version = r.u64("version")?;
        let obs_dim = r.usize32("obs_dim")?;
        let act_dim = r.usize32("act_dim")?;
        let n_hidden = r.usize32("hidden count")?;
        if n_hidden > 64 {
            return Err(Error::BadBundle(format!(
                "{n_hidden} hidden layers is implausible"
            )));
        }
        let hidden = (0..n_hidden)
            .map(|_| r.usize32("hidden width"))
            .collect::<Result<Vec<_>, _>>()?;
        let (obs_stack, action_repeat) = if format >= 2 {
            (r.usize32("obs_stack")?, r.usize32("action_repeat")?)
        } else {
            (1, 1)
        };
        let spec = PolicySpec {
            obs_stack,
            action_repeat,
            ..PolicySpec::new(obs_dim, act_dim, hidden)
        };
        let layout = ActorCritic::layout_for(&spec)?;
        let n_tensors = r.usize32("tensor count")?;
        if n_tensors != layout.entries().len() {
            return Err(Error::BadBundle(format!(
                "{n_tensors} tensors listed, the spec has {}",
                layout.entries().len()
            )));
        }
        for e in layout.entries() {
            let len = usize::from(r.u16("name length")?);
            let name = std::str::from_utf8(r.take(len, "tensor name")?)
                .map_err(|_| Error::BadBundle("tensor name is not UTF-8".into()))?;
            let rank = r.usize32("tensor rank")?;
            if rank > 8 {
                return Err(Error::BadBundle(format!("tensor {name} has rank {rank}")));
            }
            let shape = (0..rank)
                .map(|_| r.usize32("tensor dim"))
                .collect::<Result<Vec<_>, _>>()?;
            if name != e.name || shape != e.shape {
                return Err(Error::BadBundle(format!(
                    "tensor {name} {shape:?} where the spec expects {} {:?}",
                    e.name, e.shape
                )));
            }
        }
        let n_params = r.u64("parameter count")?;
        if n_params != layout.len() as u64 {
            return Err(Error::BadBundle(format!(
                "{n_params} parameters, the spec has {}",
                layout.len()
            )));
        }
        let params = (0..layout.len())
            .map(|_| r.f32("parameters"))
            .collect::<Result<Vec<_>, _>>()?;
        let policy = ActorCritic::from_params(spec, params)?;
        let flags = r.u8("flags")?;
        if flags & !0b11 != 0 {
            return Err(Error::BadBundle(format!("unknown flags {flags:#04x}")));
        }
        let obs_norm = if flags & 1 != 0 {
            let clip = r.f32("obs clip")?;
            let eps = r.f32("obs epsilon")?;
            let count = r.f64("obs count")?;
            let mean = r.f64s(obs_dim, "obs mean")?;
            let var = r.f64s(obs_dim, "obs variance")?;
            Some(ObsNormalizer::from_stats(
                RunningMeanStd::from_parts(count, mean, var)?,
                clip,
                eps,
            ))
        } else {
            None
        };
        let return_stats = if flags & 2 != 0 {
            let count = r.f64("return count")?;
            let mean = r.f64("return mean")?;
            let var = r.f64("return variance")?;
            Some(RunningMeanStd::from_parts(count, vec![mean], vec![var])?)
        } else {
            None
        };
        if r.pos != bytes.len() {
            return Err(Error::BadBundle(format!(
                "{} trailing bytes",
                bytes.len() - r.pos
            )));
        }
        Ok(Self {
            version,
            policy,
            obs_norm,
            return_stats,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bundle(with_stats: bool) -> PolicyBundle {
        let policy = ActorCritic::new(PolicySpec::new(24, 4, vec![64, 64]), 7).expect("spec");
        let (obs_norm, return_stats) = if with_stats {
            let mut n = ObsNormalizer::new(24, 10.0, 1e-8);
            let raw: Vec<f32> = (0..24 * 5).map(|i| (i as f32).sin() * 3.0).collect();
            n.update(&raw).expect("shape");
            let mut r = RunningMeanStd::new(1);
            r.update(&[1.0, 2.0, 4.0]).expect("shape");
            (Some(n), Some(r))
        } else {
            (None, None)
        };
        PolicyBundle {
            version: 12,
            policy,
            obs_norm,
            return_stats,
        }
    }

    #[test]
    fn round_trips_with_and_without_stats() {
        for with in [true, false] {
            let b = bundle(with);
            let bytes = b.to_bytes();
            let back = PolicyBundle::from_bytes(&bytes).expect("decodes");
            assert_eq!(back.version, 12);
            assert_eq!(back.policy.params(), b.policy.params());
            assert_eq!(back.policy.spec(), b.policy.spec());
            assert_eq!(back.obs_norm.is_some(), with);
            if let (Some(x), Some(y)) = (&back.obs_norm, &b.obs_norm) {
                assert_eq!(x.stats().count(), y.stats().count());
                assert_eq!(x.stats().mean(), y.stats().mean());
                for (a, e) in x.stats().var().iter().zip(y.stats().var()) {
                    assert!((a - e).abs() <= 1e-12 * e.abs());
                }
            }
            assert_eq!(
                back.return_stats.as_ref().map(|s| s.count()),
                b.return_stats.as_ref().map(|s| s.count())
            );
        }
    }

    #[test]
    fn obs_stack_and_action_repeat_round_trip_and_old_bundles_read_as_one() {
        let spec = PolicySpec::stacked(24, 4, vec![16], 3, 2);
        assert_eq!(spec.obs_dim, 72);
        let mut n = ObsNormalizer::new(72, 10.0, 1e-8);
        n.update(&[0.5; 72 * 2]).expect("shape");
        let b = PolicyBundle {
            version: 3,
            policy: ActorCritic::new(spec.clone(), 1).expect("spec"),
            obs_norm: Some(n),
            return_stats: None,
        };
        let bytes = b.to_bytes();
        assert_eq!(
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]),
            2
        );
        let back = PolicyBundle::from_bytes(&bytes).expect("decodes");
        assert_eq!(back.policy.spec(), &spec);
        assert_eq!(
            (
                back.policy.spec().obs_stack,
                back.policy.spec().action_repeat
            ),
            (3, 2)
        );
        assert_eq!(back.policy.spec().env_obs_dim(), 24);
        assert_eq!(back.policy.params(), b.policy.params());
        // A plain policy keeps format 1, which reads as a stack of 1 and a repeat of 1.
        let plain = bundle(false).to_bytes();
        assert_eq!(
            u32::from_le_bytes([plain[8], plain[9], plain[10], plain[11]]),
            1
        );
        let spec = PolicyBundle::from_bytes(&plain)
            .expect("decodes")
            .policy
            .spec()
            .clone();
        assert_eq!((spec.obs_stack, spec.action_repeat), (1, 1));
        // A stack outside the range is refused.
        let mut bad = bytes.clone();
        // magic 8 + format 4 + version 8 + obs/act 8 + n_hidden 4 + one width 4 = 36.
        bad[36] = 0;
        assert!(PolicyBundle::from_bytes(&bad).is_err(), "obs_stack 0");
    }

    #[test]
    fn header_is_self_describing() {
        let bytes = bundle(false).to_bytes();
        assert_eq!(&bytes[..8], BUNDLE_MAGIC);
        assert_eq!(
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]),
            1
        );
        let text = String::from_utf8_lossy(&bytes);
        assert!(text.contains("actor.0.weight") && text.contains("critic.2.bias"));
    }

    #[test]
    fn rejects_corruption() {
        let bytes = bundle(true).to_bytes();
        assert!(
            PolicyBundle::from_bytes(&bytes[..bytes.len() - 1]).is_err(),
            "truncated"
        );
        let mut extra = bytes.clone();
        extra.push(0);
        assert!(PolicyBundle::from_bytes(&extra).is_err(), "trailing");
        let mut magic = bytes.clone();
        magic[0] = b'X';
        assert!(PolicyBundle::from_bytes(&magic).is_err(), "magic");
        let mut format = bytes.clone();
        format[8] = 9;
        assert!(PolicyBundle::from_bytes(&format).is_err(), "format");
        let mut dims = bytes.clone();
        dims[20] = 25; // obs_dim 24 → 25: the tensor table no longer matches
        assert!(PolicyBundle::from_bytes(&dims).is_err(), "spec");
        assert!(PolicyBundle::from_bytes(&[]).is_err());
    }
}
