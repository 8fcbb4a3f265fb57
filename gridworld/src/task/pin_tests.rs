//! v1 and v2 pinned (issue 28, item 3): task v3 adds rules behind config fields whose defaults
//! are v1/v2 behaviour, so the v1 and v2 presets' ceiling tables and episodes must stay bit for
//! bit what they were before v3 existed. The numbers below were recorded at c24e462, before any
//! v3 change (`gridworld ceiling --task NAME --episodes 200 --json` gives the same figures at
//! 200 episodes: pf9-v2 100.0 / 93.0 / 84.5 / 5.5 %).

use obs::End;

use super::ceiling::{self, evaluation_episodes};
use super::split::{EVAL_SEED, FNV_OFFSET, fnv};
use super::{PersonFollowing, PersonFollowingConfig, Split, scripted_follower};

/// FNV-1a over every byte a scripted follower's episode shows: both images, the estimate, the
/// plan, rewards and endings, step by step.
fn episode_digest(env: &PersonFollowing) -> u64 {
    let mut e = env.clone();
    let mut h = FNV_OFFSET;
    let eat = |h: &mut u64, bytes: &[u8]| bytes.iter().for_each(|&b| *h = fnv(*h, b as i32));
    loop {
        eat(&mut h, e.ego_image());
        eat(&mut h, e.leader_image());
        eat(&mut h, e.plan());
        let est = e.leader_estimate();
        eat(&mut h, &[est.known as u8, est.visible as u8, est.vx as u8, est.vy as u8, est.heading]);
        let a = scripted_follower(&mut e);
        let s = e.step(a).unwrap();
        eat(&mut h, &s.reward.to_bits().to_le_bytes());
        eat(&mut h, &[s.distance as u8, s.end as u8, s.terminated as u8, s.truncated as u8]);
        if s.end != End::Running {
            return h;
        }
    }
}

/// (escorts of omniscient, true pose, observed, blind; the sum of the four mean returns;
/// rejection rate; a digest of the episodes' keys and of the observed follower's episodes).
fn fingerprint(name: &str, n: usize) -> ([usize; 4], f64, f64, u64) {
    let cfg = PersonFollowingConfig::preset(name).unwrap();
    let c = ceiling::ceiling(cfg, n, EVAL_SEED, Split::Eval, 2).unwrap();
    let count = |f: &dyn Fn(&ceiling::EpisodeCeiling) -> bool| c.episodes.iter().filter(|e| f(e)).count();
    let escorts = [
        count(&|e| e.omniscient.escort),
        count(&|e| e.true_pose.escorted),
        count(&|e| e.observed.escorted),
        count(&|e| e.blind.escorted),
    ];
    let s = c.summary();
    let returns = s.omniscient_return + s.true_pose_return + s.observed_return + s.blind_return;
    let mut h = FNV_OFFSET;
    for env in evaluation_episodes(cfg, n, EVAL_SEED).unwrap() {
        h = fnv(fnv(h, env.episode_key() as i32), (env.episode_key() >> 32) as i32);
        let d = episode_digest(&env);
        h = fnv(fnv(h, d as i32), (d >> 32) as i32);
    }
    (escorts, returns, c.rejection_rate, h)
}

#[test]
#[ignore = "prints the fingerprints to pin (cargo test -p gridworld --release -- --ignored --nocapture)"]
fn print_v1_v2_fingerprints() {
    for name in ["pf9-v1", "pf9-v2", "pf11-v2", "pf13-v2"] {
        let (e, r, rej, h) = fingerprint(name, 40);
        println!("(\"{name}\", {e:?}, {r:?}, {rej:?}, {h:#018x}),");
    }
}

#[test]
fn v1_and_v2_ceilings_and_episodes_are_unchanged() {
    let pinned: [(&str, [usize; 4], f64, f64, u64); 4] = [
        ("pf9-v1", [23, 23, 23, 3], 235.64612499999998, 0.0, 0x6d794b10fe8b31ae),
        ("pf9-v2", [40, 35, 29, 2], 294.76374999999996, 0.047619047619047616, 0xdbcd2478a9ed8b1b),
        ("pf11-v2", [40, 39, 37, 0], 332.1621249999999, 0.024390243902439025, 0x5b1d517af49c2070),
        ("pf13-v2", [40, 36, 32, 1], 315.0798749999999, 0.024390243902439025, 0x4a479d7661038154),
    ];
    for (name, escorts, returns, rejection, digest) in pinned {
        let (e, r, rej, h) = fingerprint(name, 40);
        assert_eq!(e, escorts, "{name}: escorts of omniscient, true pose, observed, blind");
        assert_eq!(r.to_bits(), returns.to_bits(), "{name}: mean returns {r} against {returns}");
        assert_eq!(rej.to_bits(), rejection.to_bits(), "{name}: rejection rate");
        assert_eq!(h, digest, "{name}: the episodes or what the follower sees changed");
    }
}
