use wincode::TypeMeta;

use super::*;
use crate::messages::{BatchShape, ControlCommand, EpisodeSummary, WeightVersions};
use crate::{ModelId, PerModel, SCHEMA_VERSION, sample};

fn limits() -> Limits {
    Limits::default()
}

#[test]
fn every_message_round_trips_at_realistic_sizes() {
    let b = sample::experience(sample::REALISTIC, 7);
    let bytes = encode(&b);
    assert_eq!(bytes.len(), encoded_len(&b));
    assert_eq!(decode_experience(&bytes, &limits()), Ok(b));

    for (i, model) in crate::ModelId::ALL.into_iter().enumerate() {
        let w = sample::weights(model, 100_000, i as u64);
        assert_eq!(decode_weights(&encode(&w), &limits()), Ok(w));
    }
    for r in [sample::hello(1), sample::stats(0, 2), sample::stats(300, 3)] {
        assert_eq!(decode_report(&encode(&r), &limits()), Ok(r));
    }
    for cmd in [
        ControlCommand::Stop,
        ControlCommand::Pause,
        ControlCommand::Resume,
        ControlCommand::Hold,
        ControlCommand::Release,
    ] {
        let c = sample::control(cmd);
        assert_eq!(decode_control(&encode(&c), &limits()), Ok(c));
    }
}

#[test]
fn tiny_and_maximal_shapes_round_trip() {
    let b = sample::experience(sample::TINY, 1);
    assert_eq!(decode_experience(&encode(&b), &limits()), Ok(b));
    let big = crate::BatchShape { num_envs: 64, steps: 64, view_size: 15, horizon: 32, belief_dim: 0 };
    let b = sample::experience(big, 2);
    assert_eq!(decode_experience(&encode(&b), &limits()), Ok(b));
}

#[test]
fn encode_into_replaces_and_reuses_the_buffer() {
    let c = sample::control(ControlCommand::Pause);
    let mut buf = vec![0xAA; 4096];
    let cap = buf.capacity();
    encode_into(&c, &mut buf);
    assert_eq!(buf, encode(&c));
    assert_eq!(buf.capacity(), cap);
}

/// The bincode legacy layout, byte by byte: u16/u32/u64/f32 little-endian, strings and vectors as a
/// u64 length then the items, enums as a u32 variant index.
#[test]
fn layout_is_bincode_legacy() {
    let c = Control { schema: SCHEMA_VERSION, run_id: "ab".into(), command: ControlCommand::Resume };
    #[rustfmt::skip]
    let want = [
        0x05, 0x00,                                     // schema: u16 5
        0x02, 0, 0, 0, 0, 0, 0, 0, b'a', b'b',          // run_id: u64 length 2, bytes
        0x02, 0x00, 0x00, 0x00,                         // command: u32 variant 2 (Resume)
    ];
    assert_eq!(encode(&c), want);

    let r = ActorReport::Stats {
        schema: SCHEMA_VERSION,
        run_id: "r".into(),
        actor_id: 0x0102_0304,
        seq: 5,
        env_steps: 6,
        episodes: 7,
        weights: PerModel([8, 9, 10]),
        steps_per_second: 1.5,
        finished: vec![EpisodeSummary {
            env: 2,
            episode: 0x1122_3344_5566_7788,
            episode_return: -2.0,
            length: 3,
            end: 4,
            behaviour: PerModel([1, 2, 3]),
        }],
        resend_from: 11,
    };
    let mut want = vec![1, 0, 0, 0]; // variant 1 (Stats)
    want.extend([5, 0]); // schema
    want.extend([1, 0, 0, 0, 0, 0, 0, 0, b'r']); // run_id
    want.extend([4, 3, 2, 1]); // actor_id
    for v in [5u64, 6, 7, 8, 9, 10] {
        want.extend(v.to_le_bytes()); // seq, env_steps, episodes, weights
    }
    want.extend(1.5f32.to_le_bytes()); // steps_per_second: 0x3fc00000
    want.extend(1u64.to_le_bytes()); // finished: one element
    want.extend([2, 0]); // env
    want.extend([0x88, 0x77, 0x66, 0x55, 0x44, 0x33, 0x22, 0x11]); // episode
    want.extend([0, 0, 0, 0xc0]); // episode_return -2.0
    want.extend([3, 0, 0, 0, 4]); // length, end
    for v in [1u64, 2, 3] {
        want.extend(v.to_le_bytes()); // behaviour
    }
    want.extend(11u64.to_le_bytes()); // resend_from
    assert_eq!(encode(&r), want);
    assert_eq!(decode_report(&want, &limits()), Ok(r));

    let h = ActorReport::Hello {
        schema: SCHEMA_VERSION,
        run_id: "r".into(),
        actor_id: 2,
        pid: 3,
        num_envs: 4,
        condition: crate::Condition::NoBelief,
        seed: 5,
        next_seq: 6,
    };
    let mut want = vec![0, 0, 0, 0, 5, 0]; // variant 0 (Hello), schema
    want.extend([1, 0, 0, 0, 0, 0, 0, 0, b'r']); // run_id
    want.extend([2, 0, 0, 0, 3, 0, 0, 0, 4, 0]); // actor_id, pid, num_envs
    want.extend([2, 0, 0, 0]); // condition: u32 variant 2 (none)
    want.extend(5u64.to_le_bytes()); // seed
    want.extend(6u64.to_le_bytes()); // next_seq
    assert_eq!(encode(&h), want);

    let a = Ack { schema: SCHEMA_VERSION, run_id: "r".into(), actor_id: 2, learner: 7, next: 8 };
    let mut want = vec![5, 0]; // schema
    want.extend([1, 0, 0, 0, 0, 0, 0, 0, b'r']); // run_id
    want.extend([2, 0, 0, 0]); // actor_id
    want.extend(7u64.to_le_bytes()); // learner
    want.extend(8u64.to_le_bytes()); // next
    assert_eq!(encode(&a), want);
    assert_eq!(decode_ack(&want, &limits()), Ok(a));
}

/// Fixed-size elements let wincode check that the whole vector is present before it allocates;
/// a dynamic element type would be allocated at the declared length (up to the preallocation cap).
#[test]
fn every_vector_element_has_a_static_size() {
    fn size<T: for<'de> SchemaRead<'de, DecodeConfig>>() -> Option<usize> {
        match T::TYPE_META {
            TypeMeta::Static { size, .. } => Some(size),
            TypeMeta::Dynamic => None,
        }
    }
    assert_eq!(size::<EpisodeSummary>(), Some(2 + 8 + 4 + 4 + 1 + 24));
    assert_eq!(size::<WeightVersions>(), Some(24));
    assert_eq!(size::<ControlCommand>(), Some(4));
    assert_eq!(size::<u64>(), Some(8));
    assert_eq!(size::<f32>(), Some(4));
    assert_eq!(size::<i16>(), Some(2));
    assert_eq!(size::<i32>(), Some(4));
}

#[test]
fn another_schema_is_reported_even_over_garbage() {
    let mut garbage = vec![0xFF; 64];
    garbage[..2].copy_from_slice(&7u16.to_le_bytes());
    let want = Err(Reject::WrongSchema { got: 7, want: SCHEMA_VERSION });
    assert_eq!(decode_experience(&garbage, &limits()).map(|_| ()), want);
    assert_eq!(decode_weights(&garbage, &limits()).map(|_| ()), want);
    assert_eq!(decode_control(&garbage, &limits()).map(|_| ()), want);
    // A report's schema follows its 4-byte variant tag.
    garbage[..4].copy_from_slice(&1u32.to_le_bytes());
    garbage[4..6].copy_from_slice(&7u16.to_le_bytes());
    assert_eq!(decode_report(&garbage, &limits()).map(|_| ()), want);

    // An otherwise valid message of another version.
    let mut c = sample::control(ControlCommand::Stop);
    c.schema = SCHEMA_VERSION + 1;
    let got = decode_control(&encode(&c), &limits()).unwrap_err();
    assert_eq!(got, Reject::WrongSchema { got: SCHEMA_VERSION + 1, want: SCHEMA_VERSION });
    assert_eq!(got.reason(), crate::RejectReason::WrongSchema);
}

#[test]
fn each_decode_step_has_its_own_rejection() {
    let l = limits();
    let bytes = encode(&sample::experience(sample::TINY, 3));

    let small = Limits { max_message_bytes: bytes.len() - 1, ..l };
    assert_eq!(
        decode_experience(&bytes, &small).unwrap_err(),
        Reject::TooLarge { len: bytes.len(), max: bytes.len() - 1 }
    );
    // Weights have their own, larger cap.
    let w = encode(&sample::weights(ModelId::Dqn, 20 << 20, 0));
    assert!(w.len() > l.max_message_bytes);
    assert!(decode_weights(&w, &l).is_ok());
    assert_eq!(
        decode_weights(&w, &Limits { max_weights_bytes: 1000, ..l }).unwrap_err().reason(),
        crate::RejectReason::TooLarge
    );

    for cut in [0, 1, bytes.len() / 2, bytes.len() - 1] {
        let err = decode_experience(&bytes[..cut], &l).unwrap_err();
        assert!(matches!(err, Reject::Malformed(_)), "cut at {cut}: {err}");
    }

    let mut long = bytes.clone();
    long.extend([0, 0, 0]);
    assert_eq!(decode_experience(&long, &l).unwrap_err(), Reject::TrailingBytes(3));

    let mut b = sample::experience(sample::TINY, 3);
    b.obs.reward[1] = f32::NAN;
    assert_eq!(
        decode_experience(&encode(&b), &l).unwrap_err(),
        Reject::NonFinite { field: "reward", index: 1 }
    );
}

#[test]
fn a_bad_variant_tag_or_bad_utf8_is_malformed() {
    let mut bytes = encode(&sample::control(ControlCommand::Stop));
    let n = bytes.len();
    bytes[n - 4..].copy_from_slice(&5u32.to_le_bytes());
    let err = decode_control(&bytes, &limits()).unwrap_err();
    assert!(matches!(err, Reject::Malformed(_)), "{err}");

    let mut bytes = encode(&sample::hello(0));
    bytes[..4].copy_from_slice(&2u32.to_le_bytes());
    assert!(matches!(decode_report(&bytes, &limits()), Err(Reject::Malformed(_))));

    // A hello's condition is typed: its u32 variant index sits before the u64 seed and next_seq.
    let mut bytes = encode(&sample::hello(0));
    let at = bytes.len() - 20;
    assert_eq!(bytes[at..at + 4], 0u32.to_le_bytes(), "the sample acts under sb");
    bytes[at..at + 4].copy_from_slice(&3u32.to_le_bytes());
    assert!(matches!(
        decode_report(&bytes, &limits()),
        Ok(ActorReport::Hello { condition: crate::Condition::Reference, .. })
    ));
    bytes[at..at + 4].copy_from_slice(&4u32.to_le_bytes());
    assert!(matches!(decode_report(&bytes, &limits()), Err(Reject::Malformed(_))));

    let mut bytes = encode(&sample::control(ControlCommand::Stop));
    bytes[10] = 0xFF; // first byte of the run id
    let err = decode_control(&bytes, &limits()).unwrap_err();
    assert!(matches!(&err, Reject::Malformed(m) if m.starts_with("Control:")), "{err}");
}

#[test]
fn huge_declared_lengths_fail_before_allocating() {
    // The run id's length prefix of a control message, claiming 2^40 bytes and u64::MAX bytes.
    for claim in [1u64 << 40, u64::MAX, (MAX_SEQUENCE_BYTES as u64) - 1] {
        let mut bytes = encode(&sample::control(ControlCommand::Stop));
        bytes[2..10].copy_from_slice(&claim.to_le_bytes());
        let err = decode_control(&bytes, &limits()).unwrap_err();
        assert!(matches!(err, Reject::Malformed(_)), "{claim}: {err}");
    }
}

#[test]
fn the_in_place_reader_reads_what_the_decoder_decodes() {
    let l = limits();
    for (i, shape) in [
        sample::REALISTIC,
        BatchShape { num_envs: 1, steps: 1, view_size: 3, horizon: 1, belief_dim: 0 },
        BatchShape { num_envs: 3, steps: 5, view_size: 7, horizon: 4, belief_dim: 12 },
    ]
    .into_iter()
    .enumerate()
    {
        let b = sample::experience(shape, 30 + i as u64);
        let bytes = encode(&b);
        let view = parse_experience(&bytes, &l).unwrap();
        assert_eq!(view.to_owned(), b);
        assert_eq!(view.obs.reward.get(1), b.obs.reward[1]);
        // one byte in front: every wider column lies unaligned, and reads the same
        let mut shifted = vec![0u8];
        shifted.extend_from_slice(&bytes);
        assert_eq!(parse_experience(&shifted[1..], &l).unwrap().to_owned(), b);
        // the same rejections, step by step
        assert!(matches!(parse_experience(&bytes[..bytes.len() - 1], &l), Err(Reject::Malformed(_))));
        let mut long = bytes.clone();
        long.push(0);
        assert_eq!(parse_experience(&long, &l).unwrap_err(), Reject::TrailingBytes(1));
        let small = Limits { max_message_bytes: bytes.len() - 1, ..l };
        assert!(matches!(parse_experience(&bytes, &small), Err(Reject::TooLarge { .. })));
        let mut nan = b.clone();
        nan.obs.reward[0] = f32::NAN;
        let bytes = encode(&nan);
        assert_eq!(parse_experience(&bytes, &l).unwrap_err(), decode_experience(&bytes, &l).unwrap_err());
    }
}
