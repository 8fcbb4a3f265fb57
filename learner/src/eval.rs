//! Greedy evaluation on held-out episodes (SPEC §5, §7): the first episode of each of `episodes`
//! evaluation streams ([`Split::Eval`], streams `(eval_seed, 0..episodes)`), which no training
//! stream can draw (`gridworld::task::split`) and which are the same for every run and condition;
//! actions argmax Q under the learner's current models. `gridworld ceiling` searches exactly
//! these episodes.

use gridworld::task::{BatchEnv, BatchObs, Split};
use obs::End;

use crate::trainer::Trainers;

/// What an evaluation measured.
#[derive(Clone, Debug, PartialEq)]
pub struct EvalResult {
    pub episodes: usize,
    pub mean_return: f64,
    pub median_return: f64,
    pub escort_rate: f64,
    /// Mean over every decision of every episode of KL(b_n ‖ b̂): how far the b̂ the policy acted
    /// on was from the leader's true belief q(s | leader's view), averaged over the factors
    /// (`models::policy::kl_to_leader`, the pre-training report's measure on these episodes).
    pub belief_kl: f64,
}

/// Runs `episodes` greedy episodes with the policy of `trainers` (`models::policy`, as actors
/// act, without exploration; through the evaluation's cache of perspective shifts).
pub fn evaluate(trainers: &Trainers, cfg: &config::RunConfig, episodes: usize) -> anyhow::Result<EvalResult> {
    let n = episodes.max(1);
    let mut env = BatchEnv::with_split(cfg.task, n, cfg.learner.eval_seed, Split::Eval)?;
    let mut obs = BatchObs::new(&cfg.task, n);
    env.observe(&mut obs);
    let mut done = vec![false; n];
    let mut returns = vec![0.0f64; n];
    let mut escorted = vec![false; n];
    let (mut kl_sum, mut decisions) = (0.0f64, 0u64);
    let policy = trainers.eval_policy();
    for _ in 0..=cfg.task.max_steps {
        if done.iter().all(|&d| d) {
            break;
        }
        let (actions, kl) = policy.greedy_and_kl(&obs.obs)?;
        for (i, k) in kl.into_iter().enumerate() {
            if !done[i] {
                kl_sum += k;
                decisions += 1;
            }
        }
        env.step(&actions, &mut obs)?;
        for i in 0..n {
            if !done[i] && obs.ended(i) {
                done[i] = true;
                returns[i] = obs.episode_return[i] as f64;
                escorted[i] = obs.obs.end_of(i) == End::Escorted;
            }
        }
    }
    for i in 0..n {
        if !done[i] {
            returns[i] = obs.episode_return[i] as f64;
        }
    }
    Ok(EvalResult {
        episodes: n,
        mean_return: returns.iter().sum::<f64>() / n as f64,
        median_return: charts::median(&returns),
        escort_rate: escorted.iter().filter(|&&e| e).count() as f64 / n as f64,
        belief_kl: kl_sum / decisions.max(1) as f64,
    })
}
