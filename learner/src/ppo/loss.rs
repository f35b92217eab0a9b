//! The PPO minibatch loss and its exact gradient: clipped surrogate, (optionally clipped)
//! value loss and entropy bonus, differentiated by hand through the Gaussian and both nets.
//!
//! `loss = policy_loss − ent_coef · entropy + vf_coef · value_loss`, with (per sample, then
//! averaged) `policy_loss = −w·min(r·A, clip(r, 1±ε)·A)`, `r = exp(log π − log π_prox)`, and
//! `value_loss = (R − V')²` where `V' = V` or, with value clipping,
//! `V' = V_old + clip(V − V_old, ±ε_v)` (Stable-Baselines3's form, no ½ factor).
//!
//! `π_prox` is the policy at the start of the update and `w = min(ρ̄, π_prox/μ)` the sample's
//! truncated importance weight to the policy μ that acted ([`Batch::weights`]): decoupled PPO
//! (Hilton et al. 2022, "Batch size-invariance for policy optimization"), which clips against
//! the proximal policy and weights back to the behaviour one. A sample acted by the proximal
//! policy itself has `w = 1` and `π_prox = μ`, which is plain PPO exactly.

use std::ops::Range;

use stride_common::policy::{ActorCritic, Mlp, MlpCache, gaussian};

use super::batch::Batch;
use crate::error::Error;

/// The coefficients of one minibatch loss (clip ranges after any annealing).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LossCoefs {
    /// Probability-ratio clip ε.
    pub clip_range: f32,
    /// Value clip ε_v; `None` = unclipped value loss.
    pub clip_range_vf: Option<f32>,
    /// Entropy bonus coefficient.
    pub ent_coef: f32,
    /// Value loss coefficient.
    pub vf_coef: f32,
    /// Normalise the minibatch's advantages to zero mean, unit std (when it has > 1 sample).
    pub normalize_advantage: bool,
}

/// The loss terms of one minibatch, for logging and the KL early stop.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct MinibatchStats {
    /// Clipped surrogate loss (to be minimised).
    pub policy_loss: f32,
    /// Value loss.
    pub value_loss: f32,
    /// Mean policy entropy.
    pub entropy: f32,
    /// `mean((r − 1) − log r)`, an unbiased, non-negative estimate of KL(prox ‖ new) for
    /// samples acted by the proximal policy.
    pub approx_kl: f32,
    /// Fraction of samples whose ratio lies outside `1 ± ε`.
    pub clipfrac: f32,
    /// The total loss.
    pub loss: f32,
}

/// Buffers reused across minibatches: one set per network, so the two halves of the loss can
/// run on two threads.
#[derive(Clone, Debug, Default)]
pub struct LossScratch {
    /// The actor's half.
    pub actor: ActorScratch,
    /// The critic's half.
    pub critic: CriticScratch,
}

/// Buffers of the actor's half of the loss.
#[derive(Clone, Debug, Default)]
pub struct ActorScratch {
    cache: MlpCache,
    obs: Vec<f32>,
    actions: Vec<f32>,
    adv: Vec<f32>,
    weights: Vec<f32>,
    d_mean: Vec<f32>,
    d_log_std: Vec<f32>,
}

/// Buffers of the critic's half of the loss.
#[derive(Clone, Debug, Default)]
pub struct CriticScratch {
    cache: MlpCache,
    obs: Vec<f32>,
    d_value: Vec<f32>,
}

/// The actor's loss terms of one minibatch (sums and means as [`MinibatchStats`] reports).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ActorTerms {
    /// Clipped surrogate loss.
    pub policy_loss: f32,
    /// Mean policy entropy.
    pub entropy: f32,
    /// The KL estimate.
    pub approx_kl: f32,
    /// Fraction of clipped ratios.
    pub clipfrac: f32,
}

fn check_minibatch(idx: &[usize], grads: &[f32], params: &[f32]) -> Result<(), Error> {
    if idx.is_empty() {
        return Err(Error::BadBatch("empty minibatch".into()));
    }
    if grads.len() != params.len() {
        return Err(Error::BadBatch(format!(
            "gradient buffer has {} entries for {} parameters",
            grads.len(),
            params.len()
        )));
    }
    Ok(())
}

/// The actor's half of the loss on the rows `idx` of `batch`: the clipped surrogate and the
/// entropy bonus, and their gradient with respect to the actor's parameters and the log-std,
/// written into `grads` (overwriting it). `net`, `params` and `grads` are the actor's part of
/// the policy ([`ActorCritic::parts`]); `log_std` is the log-std's range within it.
#[allow(clippy::too_many_arguments)]
pub fn actor_loss_and_grad(
    net: &Mlp,
    params: &[f32],
    log_std: Range<usize>,
    batch: &Batch,
    idx: &[usize],
    c: &LossCoefs,
    s: &mut ActorScratch,
    grads: &mut [f32],
) -> Result<ActorTerms, Error> {
    check_minibatch(idx, grads, params)?;
    let (od, ad) = (batch.obs_dim, batch.act_dim);
    let b = idx.len();
    s.obs.clear();
    s.actions.clear();
    s.adv.clear();
    s.weights.clear();
    for &i in idx {
        s.obs.extend_from_slice(&batch.obs[i * od..(i + 1) * od]);
        s.actions
            .extend_from_slice(&batch.actions[i * ad..(i + 1) * ad]);
        s.adv.push(batch.advantages[i]);
        s.weights.push(batch.weights[i]);
    }
    if c.normalize_advantage && b > 1 {
        let mean = s.adv.iter().map(|&a| f64::from(a)).sum::<f64>() / b as f64;
        let var = s
            .adv
            .iter()
            .map(|&a| (f64::from(a) - mean).powi(2))
            .sum::<f64>()
            / (b - 1) as f64;
        let inv = 1.0 / (var.sqrt() + 1e-8);
        for a in s.adv.iter_mut() {
            *a = ((f64::from(*a) - mean) * inv) as f32;
        }
    }
    net.forward(params, &s.obs, b, &mut s.cache);
    let log_std_values = &params[log_std.clone()];
    grads.fill(0.0);
    s.d_mean.clear();
    s.d_mean.resize(b * ad, 0.0);
    let inv_b = 1.0 / b as f32;
    let (mut pg, mut kl, mut clipped) = (0.0f64, 0.0f64, 0usize);
    s.d_log_std.clear();
    s.d_log_std.resize(ad, 0.0);
    let means = s.cache.output();
    for (k, &i) in idx.iter().enumerate() {
        let mean = &means[k * ad..(k + 1) * ad];
        let action = &s.actions[k * ad..(k + 1) * ad];
        let logp = gaussian::log_prob(mean, log_std_values, action);
        let log_ratio = logp - batch.log_probs[i];
        let ratio = log_ratio.exp();
        let (a, w) = (s.adv[k], s.weights[k]);
        let surr1 = ratio * a;
        let surr2 = ratio.clamp(1.0 - c.clip_range, 1.0 + c.clip_range) * a;
        pg -= f64::from(w * surr1.min(surr2));
        // d(−w·min(surr1, surr2))/d logp: the unclipped branch carries −w·A·r, the clipped
        // one is constant in θ. Where both are equal (ratio inside the range) they coincide.
        let d_logp = if surr1 <= surr2 {
            -a * ratio * inv_b * w
        } else {
            0.0
        };
        if d_logp != 0.0 {
            gaussian::log_prob_backward(
                mean,
                log_std_values,
                action,
                d_logp,
                &mut s.d_mean[k * ad..(k + 1) * ad],
                &mut s.d_log_std,
            );
        }
        kl += f64::from((ratio - 1.0) - log_ratio);
        if (ratio - 1.0).abs() > c.clip_range {
            clipped += 1;
        }
    }
    let entropy = gaussian::entropy(log_std_values);
    // The entropy is the same for every sample, and ∂entropy/∂log σ_j = 1.
    for (g, d) in grads[log_std].iter_mut().zip(&s.d_log_std) {
        *g = d - c.ent_coef;
    }
    net.backward(params, &s.obs, &mut s.cache, &s.d_mean, grads, None);
    Ok(ActorTerms {
        policy_loss: (pg / b as f64) as f32,
        entropy,
        approx_kl: (kl / b as f64) as f32,
        clipfrac: clipped as f32 / b as f32,
    })
}

/// The critic's half of the loss on the rows `idx` of `batch`: returns the (optionally
/// clipped) value loss and writes the gradient of `vf_coef · value_loss` with respect to the
/// critic's parameters into `grads` (overwriting it). `net`, `params` and `grads` are the
/// critic's part of the policy ([`ActorCritic::parts`]).
pub fn critic_loss_and_grad(
    net: &Mlp,
    params: &[f32],
    batch: &Batch,
    idx: &[usize],
    c: &LossCoefs,
    s: &mut CriticScratch,
    grads: &mut [f32],
) -> Result<f32, Error> {
    check_minibatch(idx, grads, params)?;
    let od = batch.obs_dim;
    let b = idx.len();
    s.obs.clear();
    for &i in idx {
        s.obs.extend_from_slice(&batch.obs[i * od..(i + 1) * od]);
    }
    net.forward(params, &s.obs, b, &mut s.cache);
    grads.fill(0.0);
    s.d_value.clear();
    s.d_value.resize(b, 0.0);
    let inv_b = 1.0 / b as f32;
    let mut vl = 0.0f64;
    let values = s.cache.output();
    for (k, &i) in idx.iter().enumerate() {
        let v = values[k];
        let (v_pred, dv_dpred) = match c.clip_range_vf {
            Some(cv) => {
                let old = batch.values[i];
                let diff = v - old;
                let inside = diff.abs() <= cv;
                (old + diff.clamp(-cv, cv), if inside { 1.0 } else { 0.0 })
            }
            None => (v, 1.0),
        };
        let err = v_pred - batch.returns[i];
        vl += f64::from(err * err);
        s.d_value[k] = c.vf_coef * 2.0 * err * inv_b * dv_dpred;
    }
    net.backward(params, &s.obs, &mut s.cache, &s.d_value, grads, None);
    Ok((vl / b as f64) as f32)
}

/// Computes the loss on the rows `idx` of `batch` and writes its gradient with respect to
/// every policy parameter into `grads` (overwriting it): the actor's half and the critic's
/// half, one after the other.
pub fn loss_and_grad(
    policy: &ActorCritic,
    batch: &Batch,
    idx: &[usize],
    c: &LossCoefs,
    s: &mut LossScratch,
    grads: &mut [f32],
) -> Result<MinibatchStats, Error> {
    if grads.len() != policy.num_params() {
        return Err(Error::BadBatch(format!(
            "gradient buffer has {} entries for {} parameters",
            grads.len(),
            policy.num_params()
        )));
    }
    let [(actor, ar), (critic, cr)] = policy.parts();
    let params = policy.params();
    let (ga, gc) = grads.split_at_mut(cr.start);
    let a = actor_loss_and_grad(
        &actor,
        &params[ar],
        policy.log_std_range(),
        batch,
        idx,
        c,
        &mut s.actor,
        ga,
    )?;
    let value_loss = critic_loss_and_grad(&critic, &params[cr], batch, idx, c, &mut s.critic, gc)?;
    Ok(MinibatchStats {
        policy_loss: a.policy_loss,
        value_loss,
        entropy: a.entropy,
        approx_kl: a.approx_kl,
        clipfrac: a.clipfrac,
        loss: a.policy_loss - c.ent_coef * a.entropy + c.vf_coef * value_loss,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use stride_common::policy::rng::{fill_standard_normal, rng_from_seed};
    use stride_common::policy::{PolicyCache, PolicySpec};

    /// Naive f64 forward of one MLP named `prefix` with exact tanh, reading tensors by name
    /// from the layout (so the layout description is exercised too).
    fn ref_mlp(net: &ActorCritic, p: &[f64], prefix: &str, x: &[f64]) -> Vec<f64> {
        let mut h = x.to_vec();
        let mut l = 0;
        while let Some(w) = net.layout().get(&format!("{prefix}.{l}.weight")) {
            let bias = net
                .layout()
                .get(&format!("{prefix}.{l}.bias"))
                .map(|e| e.offset)
                .unwrap_or(0);
            let (o, i) = (w.shape[0], w.shape[1]);
            let last = net
                .layout()
                .get(&format!("{prefix}.{}.weight", l + 1))
                .is_none();
            h = (0..o)
                .map(|j| {
                    let s =
                        p[bias + j] + (0..i).map(|k| p[w.offset + j * i + k] * h[k]).sum::<f64>();
                    if last { s } else { s.tanh() }
                })
                .collect();
            l += 1;
        }
        h
    }

    /// The whole minibatch loss in f64, straight from the formulas in the module docs.
    fn ref_loss(net: &ActorCritic, p: &[f64], batch: &Batch, idx: &[usize], c: &LossCoefs) -> f64 {
        let (od, ad) = (batch.obs_dim, batch.act_dim);
        let ls = &p[net.log_std_range()];
        let mut adv: Vec<f64> = idx
            .iter()
            .map(|&i| f64::from(batch.advantages[i]))
            .collect();
        if c.normalize_advantage && adv.len() > 1 {
            let n = adv.len() as f64;
            let m = adv.iter().sum::<f64>() / n;
            let sd = (adv.iter().map(|a| (a - m).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
            adv = adv.iter().map(|a| (a - m) / (sd + 1e-8)).collect();
        }
        let eps = f64::from(c.clip_range);
        let mut total = 0.0;
        for (k, &i) in idx.iter().enumerate() {
            let x: Vec<f64> = batch.obs[i * od..(i + 1) * od]
                .iter()
                .map(|&v| f64::from(v))
                .collect();
            let mean = ref_mlp(net, p, "actor", &x);
            let v = ref_mlp(net, p, "critic", &x)[0];
            let logp: f64 = (0..ad)
                .map(|j| {
                    let z = (f64::from(batch.actions[i * ad + j]) - mean[j]) / ls[j].exp();
                    -0.5 * z * z - ls[j] - 0.5 * std::f64::consts::TAU.ln()
                })
                .sum();
            let r = (logp - f64::from(batch.log_probs[i])).exp();
            let w = f64::from(batch.weights[i]);
            let pg = -w * (r * adv[k]).min(r.clamp(1.0 - eps, 1.0 + eps) * adv[k]);
            let vp = match c.clip_range_vf {
                Some(cv) => {
                    let old = f64::from(batch.values[i]);
                    old + (v - old).clamp(-f64::from(cv), f64::from(cv))
                }
                None => v,
            };
            let vl = (vp - f64::from(batch.returns[i])).powi(2);
            total += pg + f64::from(c.vf_coef) * vl;
        }
        let entropy: f64 = ls
            .iter()
            .map(|l| 0.5 + 0.5 * std::f64::consts::TAU.ln() + l)
            .sum();
        total / idx.len() as f64 - f64::from(c.ent_coef) * entropy
    }

    fn setup(spec: PolicySpec, n: usize, seed: u64) -> (ActorCritic, Batch) {
        let mut net = ActorCritic::new(spec.clone(), seed).expect("spec");
        // Larger weights than the init so the heads and log-std gradients are not tiny.
        let mut rng = rng_from_seed(seed, 99);
        let mut noise = vec![0.0; net.num_params()];
        fill_standard_normal(&mut rng, &mut noise);
        for (p, z) in net.params_mut().iter_mut().zip(&noise) {
            *p += 0.3 * z;
        }
        let mut b = Batch::new(spec.obs_dim, spec.act_dim);
        b.obs = vec![0.0; n * spec.obs_dim];
        fill_standard_normal(&mut rng, &mut b.obs);
        b.actions = vec![0.0; n * spec.act_dim];
        fill_standard_normal(&mut rng, &mut b.actions);
        b.advantages = vec![0.0; n];
        fill_standard_normal(&mut rng, &mut b.advantages);
        b.returns = vec![0.0; n];
        fill_standard_normal(&mut rng, &mut b.returns);
        b.weights = vec![1.0; n];
        // Old log-probs and values near the current ones, so ratios straddle the clip range
        // and some value predictions are clipped and some not.
        let mut cache = PolicyCache::default();
        net.forward(&b.obs, &mut cache).expect("shapes");
        let mut lp = vec![0.0; n];
        gaussian::log_probs(cache.means(), net.log_std(), &b.actions, &mut lp);
        let mut jitter = vec![0.0; 2 * n];
        fill_standard_normal(&mut rng, &mut jitter);
        b.log_probs = lp
            .iter()
            .zip(&jitter[..n])
            .map(|(l, j)| l + 0.3 * j)
            .collect();
        b.values = cache
            .values()
            .iter()
            .zip(&jitter[n..])
            .map(|(v, j)| v + 0.3 * j)
            .collect();
        (net, b)
    }

    /// Checks the analytic gradient of every parameter against f64 central differences of the
    /// reference loss. f32 rounding in the forward/backward (~1e-6 relative) and the tanh
    /// approximation (~2e-7 absolute) bound the analytic error far below the 2e-4 absolute +
    /// 2e-3 relative tolerance, while a missing or wrong term is an O(gradient) error.
    fn check(spec: PolicySpec, c: LossCoefs) -> MinibatchStats {
        check_with(spec, c, |_| {})
    }

    /// [`check`] on a batch that `edit` changed first.
    fn check_with(spec: PolicySpec, c: LossCoefs, edit: impl Fn(&mut Batch)) -> MinibatchStats {
        let n = 13;
        let (net, mut batch) = setup(spec, n, 4);
        edit(&mut batch);
        let idx: Vec<usize> = (0..n).rev().collect();
        let mut grads = vec![0.0; net.num_params()];
        let stats = loss_and_grad(
            &net,
            &batch,
            &idx,
            &c,
            &mut LossScratch::default(),
            &mut grads,
        )
        .expect("shapes");
        let p64: Vec<f64> = net.params().iter().map(|&v| f64::from(v)).collect();
        let want = ref_loss(&net, &p64, &batch, &idx, &c);
        assert!(
            (f64::from(stats.loss) - want).abs() < 1e-4 * (1.0 + want.abs()),
            "loss {} vs {want}",
            stats.loss
        );
        let h = 1e-6;
        for i in 0..p64.len() {
            let (mut pp, mut pm) = (p64.clone(), p64.clone());
            pp[i] += h;
            pm[i] -= h;
            let fd = (ref_loss(&net, &pp, &batch, &idx, &c)
                - ref_loss(&net, &pm, &batch, &idx, &c))
                / (2.0 * h);
            let g = f64::from(grads[i]);
            let name = net
                .layout()
                .entries()
                .iter()
                .find(|e| e.range().contains(&i))
                .map(|e| e.name.clone());
            assert!(
                (g - fd).abs() <= 2e-4 + 2e-3 * fd.abs(),
                "{name:?} [{i}]: analytic {g} vs fd {fd}"
            );
        }
        stats
    }

    fn coefs() -> LossCoefs {
        LossCoefs {
            clip_range: 0.2,
            clip_range_vf: None,
            ent_coef: 0.0,
            vf_coef: 0.0,
            normalize_advantage: true,
        }
    }

    fn specs() -> [PolicySpec; 2] {
        // All-small dimensions (plain loops) and gemm-sized hidden layers.
        [
            PolicySpec::new(5, 3, vec![7, 6]),
            PolicySpec::new(10, 4, vec![16, 12]),
        ]
    }

    #[test]
    fn policy_loss_gradient_matches_finite_differences() {
        for spec in specs() {
            let s = check(spec, coefs());
            assert!(
                s.clipfrac > 0.0 && s.clipfrac < 1.0,
                "both branches exercised: {}",
                s.clipfrac
            );
        }
    }

    #[test]
    fn value_loss_gradient_matches_finite_differences() {
        for spec in specs() {
            check(
                spec.clone(),
                LossCoefs {
                    vf_coef: 0.7,
                    clip_range: 1e3,
                    ..coefs()
                },
            );
            check(
                spec,
                LossCoefs {
                    vf_coef: 0.7,
                    clip_range_vf: Some(0.25),
                    clip_range: 1e3,
                    ..coefs()
                },
            );
        }
    }

    #[test]
    fn entropy_gradient_matches_finite_differences() {
        for spec in specs() {
            check(
                spec,
                LossCoefs {
                    ent_coef: 0.05,
                    clip_range: 1e3,
                    ..coefs()
                },
            );
        }
    }

    #[test]
    fn combined_loss_gradient_without_advantage_normalisation() {
        for spec in specs() {
            check(
                spec,
                LossCoefs {
                    ent_coef: 0.01,
                    vf_coef: 0.5,
                    clip_range_vf: Some(0.2),
                    normalize_advantage: false,
                    ..coefs()
                },
            );
        }
    }

    #[test]
    fn importance_weights_scale_each_sample_and_match_finite_differences() {
        // Any positive weights, below and above 1 (the assembler truncates at ρ̄ = 1; the
        // loss does not depend on that), a few at exactly 1.
        let weigh = |b: &mut Batch| {
            for (i, w) in b.weights.iter_mut().enumerate() {
                *w = if i % 4 == 0 {
                    1.0
                } else {
                    0.1 + 0.15 * i as f32
                };
            }
        };
        for spec in specs() {
            let weighted = check_with(spec.clone(), coefs(), weigh);
            let plain = check(spec.clone(), coefs());
            assert!(
                (weighted.policy_loss - plain.policy_loss).abs() > 1e-3,
                "the weights change the loss: {} vs {}",
                weighted.policy_loss,
                plain.policy_loss
            );
            // Ratio statistics are about π_prox, not the weights.
            assert_eq!(weighted.clipfrac, plain.clipfrac);
            assert_eq!(weighted.approx_kl, plain.approx_kl);
            check_with(
                spec,
                LossCoefs {
                    ent_coef: 0.01,
                    vf_coef: 0.5,
                    ..coefs()
                },
                weigh,
            );
        }
    }

    #[test]
    fn stats_are_zero_kl_when_policy_is_unchanged() {
        let (net, mut batch) = setup(PolicySpec::new(4, 2, vec![8]), 6, 1);
        let mut cache = PolicyCache::default();
        net.forward(&batch.obs, &mut cache).expect("shapes");
        gaussian::log_probs(
            cache.means(),
            net.log_std(),
            &batch.actions,
            &mut batch.log_probs,
        );
        let mut grads = vec![0.0; net.num_params()];
        let idx: Vec<usize> = (0..6).collect();
        let s = loss_and_grad(
            &net,
            &batch,
            &idx,
            &coefs(),
            &mut LossScratch::default(),
            &mut grads,
        )
        .expect("shapes");
        assert!(s.approx_kl.abs() < 1e-6 && s.clipfrac == 0.0);
        // With normalised advantages and ratio 1 the surrogate's mean is exactly −mean(A) = 0.
        assert!(s.policy_loss.abs() < 1e-5);
        assert!(
            loss_and_grad(
                &net,
                &batch,
                &[],
                &coefs(),
                &mut LossScratch::default(),
                &mut grads
            )
            .is_err()
        );
    }
}
