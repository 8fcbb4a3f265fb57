//! How well can *any* predictor of o_{t+1} from (o_t, a_t) do on the pre-training data? The world
//! model's next-step accuracy (issue 3 §3) is measured against this.
//!
//! The person-following views are leader-free, so o_{t+1} is a function of the map and the
//! follower's pose; what o_t does not show (cells entering the view after a move or turn) can only
//! be guessed from how often each content occurs behind such a view. The Bayes-optimal per-cell
//! predictor is the per-cell mode of p(o_{t+1} | o_t, a_t). We estimate that distribution by counting
//! over a large independent sample (seeds other than the held-out one) and score its modes on the
//! same held-out set `models pretrain` reports (seed 1 000 003, 8 000 tuples, half expert).
//! Keys the large sample never saw fall back to "the cell does not change" and are counted apart.
//!
//!     cargo run --release -p models --example next_step_ceiling [-- SAMPLE_TRANSITIONS [TASK_PRESET]]

use std::collections::HashMap;

use gridworld::task::PersonFollowingConfig;
use models::rollouts::Rollouts;
use obs::Observations;

/// Object ids of the ego views of one side: [M, vs, vs] flattened.
fn ids(o: &Observations) -> Vec<u8> {
    Observations::object_ids(&o.ego_image).collect()
}

const CLASSES: usize = 11;

fn main() {
    let sample: usize = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(2_000_000);
    let task = match std::env::args().nth(2) {
        Some(name) => PersonFollowingConfig::preset(&name).unwrap_or_else(|e| panic!("{e}")),
        None => PersonFollowingConfig::default(),
    };
    let cells = task.view_size * task.view_size;
    // as `models pretrain` (seed 0): training set seed 0, held-out seed 0 + 1 000 003
    let held = Rollouts::collect(task, 8_000, 1_000_003, 0.5);
    let (held_obs, held_next) = (ids(&held.data.s), ids(&held.data.next));
    let mut table: HashMap<(Vec<u8>, u8), Vec<u32>> = HashMap::new();
    let chunk = 200_000;
    for (k, start) in (0..sample).step_by(chunk).enumerate() {
        let r = Rollouts::collect(task, chunk.min(sample - start), 77_000 + k as u64, 0.5);
        let (obs, next) = (ids(&r.data.s), ids(&r.data.next));
        for i in 0..r.len() {
            let key = (obs[i * cells..(i + 1) * cells].to_vec(), r.data.action[i]);
            let counts = table.entry(key).or_insert_with(|| vec![0; cells * CLASSES]);
            for (c, &v) in next[i * cells..(i + 1) * cells].iter().enumerate() {
                counts[c * CLASSES + v as usize] += 1;
            }
        }
    }
    let (mut hit, mut hit_cells, mut hit_right, mut miss_cells, mut miss_right) =
        (0usize, 0usize, 0usize, 0, 0);
    for i in 0..held.len() {
        let obs = &held_obs[i * cells..(i + 1) * cells];
        let next = &held_next[i * cells..(i + 1) * cells];
        match table.get(&(obs.to_vec(), held.data.action[i])) {
            Some(counts) => {
                hit += 1;
                for (c, &v) in next.iter().enumerate() {
                    let row = &counts[c * CLASSES..(c + 1) * CLASSES];
                    let mode = (0..CLASSES).max_by_key(|&k| (row[k], std::cmp::Reverse(k))).unwrap();
                    hit_cells += 1;
                    hit_right += (mode == v as usize) as usize;
                }
            }
            None => {
                for (c, &v) in next.iter().enumerate() {
                    miss_cells += 1;
                    miss_right += (obs[c] == v) as usize;
                }
            }
        }
    }
    let pct = |a: usize, b: usize| 100.0 * a as f64 / b.max(1) as f64;
    println!("| estimate of the next-step ceiling | value |");
    println!("|---|---:|");
    println!("| independent sample (tuples) | {sample} |");
    println!("| distinct (o_t, a_t) keys in it | {} |", table.len());
    println!(
        "| held-out tuples whose key it saw | {} of {} ({:.1} %) |",
        hit,
        held.len(),
        pct(hit, held.len())
    );
    println!("| per-cell accuracy of the mode predictor on those | {:.2} % |", pct(hit_right, hit_cells));
    println!("| per-cell accuracy of \"unchanged\" on the rest | {:.2} % |", pct(miss_right, miss_cells));
    println!(
        "| overall (the ceiling estimate) | {:.2} % |",
        pct(hit_right + miss_right, hit_cells + miss_cells)
    );
}
