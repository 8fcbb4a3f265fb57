use super::*;
use crate::messages::{BatchShape, ControlCommand};
use crate::{ModelId, sample};

/// A broken rule: the field it must be reported for, and how to break it.
type Case<T> = (&'static str, fn(&mut T));

fn limits() -> Limits {
    Limits::default()
}

fn batch() -> ExperienceBatch {
    sample::experience(BatchShape { num_envs: 3, steps: 6, view_size: 5, horizon: 4, belief_dim: 0 }, 11)
}

/// The field an invalid batch is rejected for.
fn field_of(b: &ExperienceBatch) -> &'static str {
    match experience(b, &limits()) {
        Err(Reject::Invalid { field, .. } | Reject::NonFinite { field, .. }) => field,
        other => panic!("expected Invalid or NonFinite, got {other:?}"),
    }
}

#[test]
fn samples_are_valid() {
    for seed in 0..50 {
        let shape = BatchShape {
            num_envs: 1 + seed as u16 % 5,
            steps: 1 + seed as u16 % 9,
            view_size: 3,
            horizon: 2,
            belief_dim: [0, 6][seed as usize % 2],
        };
        experience(&sample::experience(shape, seed), &limits()).unwrap();
    }
    experience(&ExperienceBatch::zeroed("r", 0, sample::REALISTIC), &limits()).unwrap();
    weights(&sample::weights(ModelId::Bridge, 10, 0), &limits()).unwrap();
    report(&sample::hello(0), &limits()).unwrap();
    report(&sample::stats(20, 0), &limits()).unwrap();
    control(&sample::control(ControlCommand::Pause), &limits()).unwrap();
}

#[test]
fn header_ranges() {
    let cases: [Case<ExperienceBatch>; 9] = [
        ("run_id", |b| b.run_id = "bad run".into()),
        ("num_envs", |b| b.num_envs = 0),
        ("num_envs", |b| b.num_envs = 1025),
        ("steps", |b| b.steps = 0),
        ("view_size", |b| b.obs.view_size = 4),
        ("view_size", |b| b.obs.view_size = 1),
        ("view_size", |b| b.obs.view_size = 17),
        ("horizon", |b| b.obs.horizon = 0),
        ("horizon", |b| b.obs.horizon = 33),
    ];
    for (field, break_it) in cases {
        let mut b = batch();
        break_it(&mut b);
        assert_eq!(field_of(&b), field);
    }
    let mut b = batch();
    b.schema = 0;
    assert_eq!(experience(&b, &limits()), Err(Reject::WrongSchema { got: 0, want: SCHEMA_VERSION }));
}

#[test]
fn every_array_length_is_checked() {
    let cases: [Case<ExperienceBatch>; 15] = [
        ("episode", |b| b.obs.episode.truncate(b.obs.episode.len() - 1)),
        ("ego_image", |b| b.obs.ego_image.push(0)),
        ("direction", |b| b.obs.direction.truncate(b.obs.direction.len() - 1)),
        ("reward", |b| b.obs.reward.push(0.0)),
        ("flags", |b| b.obs.flags.truncate(b.obs.flags.len() - 1)),
        ("end", |b| b.obs.end.push(0)),
        ("belief", |b| b.obs.belief.push(0.5)),
        ("leader_vx", |b| b.obs.leader.vx.truncate(b.obs.leader.vx.len() - 1)),
        ("leader_vy", |b| b.obs.leader.vy.clear()),
        ("leader_heading", |b| b.obs.leader.heading.push(0)),
        ("leader_age", |b| b.obs.leader.age.truncate(b.obs.leader.age.len() - 1)),
        ("plan", |b| b.obs.plan.truncate(b.obs.plan.len() - 1)),
        ("leader_image", |b| b.obs.leader_image.truncate(3)),
        ("leader_pose", |b| b.obs.leader_pose.extend([0, 0, 0])),
        ("action", |b| b.action.push(0)),
    ];
    for (field, break_it) in cases {
        let mut b = batch();
        break_it(&mut b);
        assert_eq!(field_of(&b), field);
    }
    // A consistent change of shape is not a length error of any field.
    let mut b = batch();
    b.steps = 5;
    assert_eq!(field_of(&b), "episode");
}

#[test]
fn value_tables() {
    let cases: [Case<ExperienceBatch>; 18] = [
        ("ego_image", |b| b.obs.ego_image[0] = 11),
        ("ego_image", |b| b.obs.ego_image[4] = 6),
        ("ego_image", |b| b.obs.ego_image[8] = 3),
        ("leader_image", |b| *b.obs.leader_image.last_mut().unwrap() = 3),
        ("direction", |b| b.obs.direction[2] = 4),
        ("leader_heading", |b| b.obs.leader.heading[0] = 200),
        ("plan", |b| b.obs.plan[5] = 4),
        ("action", |b| b.action[1] = 4),
        ("flags", |b| b.obs.flags[3] |= 64),
        ("flags", |b| b.obs.flags[3] |= obs::flags::BELIEFS), // without belief_dim
        ("end", |b| b.obs.end[1] = 7),
        ("end", |b| b.obs.end[1] = if b.obs.end[1] == 0 { obs::End::Lost.code() } else { 0 }),
        ("reward", |b| b.obs.reward[4] = f32::INFINITY),
        ("reward", |b| b.obs.reward[4] = 1e5),
        ("leader_pose", |b| b.obs.leader_pose[0] = -1),
        ("leader_pose", |b| b.obs.leader_pose[4] = 65),
        ("leader_pose", |b| b.obs.leader_pose[5] = 4),
        ("leader_vx", |b| b.obs.leader.vx[0] = i16::MIN),
    ];
    for (field, break_it) in cases {
        let mut b = batch();
        break_it(&mut b);
        assert_eq!(field_of(&b), field);
    }
    let mut b = batch();
    b.obs.reward[2] = f32::NAN;
    assert_eq!(experience(&b, &limits()), Err(Reject::NonFinite { field: "reward", index: 2 }));
    // The bounds follow the limits.
    let mut b = batch();
    b.obs.reward[1] = 50.0;
    assert!(experience(&b, &limits()).is_ok());
    assert!(experience(&b, &Limits { max_abs_reward: 10.0, ..limits() }).is_err());
}

#[test]
fn beliefs_are_probabilities() {
    let shape = BatchShape { num_envs: 2, steps: 3, view_size: 3, horizon: 2, belief_dim: 4 };
    let b = sample::experience(shape, 3);
    assert!(experience(&b, &limits()).is_ok());
    let mut bad = b.clone();
    bad.obs.belief[5] = f32::NAN;
    assert_eq!(experience(&bad, &limits()), Err(Reject::NonFinite { field: "belief", index: 5 }));
    for v in [-0.1, 1.5] {
        let mut bad = b.clone();
        bad.obs.belief[2] = v;
        assert_eq!(field_of(&bad), "belief");
    }
    let mut bad = b.clone();
    bad.obs.belief_dim = 5000;
    assert_eq!(field_of(&bad), "belief_dim");
}

#[test]
fn stream_bookkeeping() {
    let t1 = 7;
    // An episode id that changes without IS_FIRST.
    let mut b = ExperienceBatch::zeroed(
        "r",
        0,
        BatchShape { num_envs: 2, steps: 6, view_size: 3, horizon: 1, belief_dim: 0 },
    );
    b.obs.episode[t1 + 3] = 9;
    assert_eq!(field_of(&b), "episode");
    // IS_FIRST without a new id.
    let mut b = ExperienceBatch::zeroed("r", 0, b.shape());
    b.obs.flags[2] = flags::IS_FIRST;
    assert_eq!(field_of(&b), "episode");
    // IS_FIRST at t = 0 needs nothing before it; a proper restart passes.
    b.obs.flags[0] = flags::IS_FIRST;
    b.obs.flags[1] = flags::TERMINATED;
    b.obs.end[1] = obs::End::Escorted.code();
    b.obs.episode[2..t1].fill(1);
    assert!(experience(&b, &limits()).is_ok());
    // An end not followed by IS_FIRST.
    b.obs.flags[2] = 0;
    assert_eq!(field_of(&b), "flags");
    // IS_FIRST and an end on one observation; VISIBLE without KNOWN.
    let mut b = ExperienceBatch::zeroed("r", 0, b.shape());
    b.obs.flags[t1] = flags::IS_FIRST | flags::TRUNCATED;
    b.obs.end[t1] = obs::End::MaxSteps.code();
    assert_eq!(field_of(&b), "flags");
    b.obs.end[t1] = 0;
    b.obs.flags[t1] = flags::VISIBLE;
    assert_eq!(field_of(&b), "flags");
    b.obs.flags[t1] = flags::VISIBLE | flags::KNOWN;
    assert!(experience(&b, &limits()).is_ok());
}

#[test]
fn weights_rules() {
    let l = limits();
    let cases: [Case<WeightsMessage>; 8] = [
        ("run_id", |w| w.run_id.clear()),
        ("version", |w| w.version = 0),
        ("arch_hash", |w| w.arch_hash.clear()),
        ("arch_hash", |w| w.arch_hash = "a b".into()),
        ("safetensors", |w| w.safetensors.truncate(7)),
        ("safetensors", |w| w.safetensors[..8].copy_from_slice(&u64::MAX.to_le_bytes())),
        ("safetensors", |w| w.safetensors[..8].copy_from_slice(&0u64.to_le_bytes())),
        ("safetensors", |w| w.safetensors[8] = b'['),
    ];
    for (field, break_it) in cases {
        let mut w = sample::weights(ModelId::Dqn, 16, 1);
        break_it(&mut w);
        match weights(&w, &l) {
            Err(Reject::Invalid { field: f, .. }) => assert_eq!(f, field),
            other => panic!("{field}: {other:?}"),
        }
    }
    let mut w = sample::weights(ModelId::Dqn, 16, 1);
    w.arch_hash = "x".repeat(l.max_string + 1);
    assert!(matches!(weights(&w, &l), Err(Reject::Invalid { field: "arch_hash", .. })));
    // A header that exactly fills the file is fine.
    let mut w = sample::weights(ModelId::Dqn, 0, 1);
    let n = w.safetensors.len() as u64 - 8;
    w.safetensors[..8].copy_from_slice(&n.to_le_bytes());
    assert!(weights(&w, &l).is_ok());
    // An unknown model is no value of the type: the decoder refuses its variant tag.
    let w = sample::weights(ModelId::Bridge, 16, 1);
    let mut bytes = crate::encode(&w);
    let tag = 2 + 8 + w.run_id.len();
    assert_eq!(bytes[tag..tag + 4], 1u32.to_le_bytes());
    bytes[tag..tag + 4].copy_from_slice(&3u32.to_le_bytes());
    assert_eq!(crate::decode_weights(&bytes, &l).unwrap_err().reason(), crate::RejectReason::Malformed);
}

#[test]
fn report_rules() {
    let l = limits();
    let field = |r: &ActorReport| match report(r, &l) {
        Err(Reject::Invalid { field, .. } | Reject::NonFinite { field, .. }) => field,
        other => panic!("{other:?}"),
    };
    let mut h = sample::hello(0);
    if let ActorReport::Hello { num_envs, .. } = &mut h {
        *num_envs = 0;
    }
    assert_eq!(field(&h), "num_envs");

    let cases: [Case<ActorReport>; 7] = [
        ("run_id", |r| *r = with_run(r, "x/y")),
        ("steps_per_second", |r| *stats_mut(r).0 = f32::NAN),
        ("steps_per_second", |r| *stats_mut(r).0 = -1.0),
        ("finished.env", |r| stats_mut(r).1[0].env = 1024),
        ("finished.episode_return", |r| stats_mut(r).1[1].episode_return = f32::NEG_INFINITY),
        ("finished.length", |r| stats_mut(r).1[2].length = 0),
        ("finished.end", |r| stats_mut(r).1[3].end = 7),
    ];
    for (name, break_it) in cases {
        let mut r = sample::stats(4, 9);
        break_it(&mut r);
        assert_eq!(field(&r), name);
    }
    let r = sample::stats(5, 1);
    assert!(report(&r, &l).is_ok());
    assert_eq!(field_of_report(&r, &Limits { max_finished: 4, ..l }), "finished");
    let mut r = sample::stats(1, 1);
    if let ActorReport::Stats { schema, .. } = &mut r {
        *schema = SCHEMA_VERSION + 1;
    }
    assert_eq!(report(&r, &l), Err(Reject::WrongSchema { got: SCHEMA_VERSION + 1, want: SCHEMA_VERSION }));
}

fn field_of_report(r: &ActorReport, l: &Limits) -> &'static str {
    match report(r, l) {
        Err(Reject::Invalid { field, .. }) => field,
        other => panic!("{other:?}"),
    }
}

fn stats_mut(r: &mut ActorReport) -> (&mut f32, &mut Vec<EpisodeSummary>) {
    match r {
        ActorReport::Stats { steps_per_second, finished, .. } => (steps_per_second, finished),
        ActorReport::Hello { .. } => unreachable!("a stats report"),
    }
}

fn with_run(r: &ActorReport, id: &str) -> ActorReport {
    let mut r = r.clone();
    match &mut r {
        ActorReport::Hello { run_id, .. } | ActorReport::Stats { run_id, .. } => *run_id = id.into(),
    }
    r
}

#[test]
fn control_rules() {
    let mut c = sample::control(ControlCommand::Stop);
    c.run_id = "é".into();
    assert!(matches!(control(&c, &limits()), Err(Reject::Invalid { field: "run_id", .. })));
    c.run_id = "ok".into();
    c.schema = 9;
    assert_eq!(control(&c, &limits()), Err(Reject::WrongSchema { got: 9, want: SCHEMA_VERSION }));
}
