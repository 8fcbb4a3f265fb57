//! The learner's metric set (SPEC §6 names, base units).

use node::metrics::{MetricSet, latency_buckets, return_buckets};
use prometheus::{Histogram, HistogramVec, IntCounter, IntCounterVec, IntGauge, IntGaugeVec};

/// Every learner metric.
pub struct LearnerMetrics {
    pub set: MetricSet,
    pub received: IntCounter,
    pub batches: IntCounter,
    pub rejected: IntCounterVec,
    pub lost: IntCounter,
    /// Batches an actor dropped unacknowledged (its outbox bound reached).
    pub dropped: IntCounter,
    /// Batches received again that the learner already held (re-sends), not inserted.
    pub duplicates: IntCounter,
    /// Batches missing from the sequences now, that a re-send may still fill.
    pub missing: IntGauge,
    /// Records of the replay log: written, and those that failed to write or load.
    pub replay_log: IntCounterVec,
    /// Bytes of the replay log on disk.
    pub replay_log_bytes: IntGauge,
    pub batch_bytes: Histogram,
    /// Experience messages taken from the subscriber queue in one drain (≤ learner.queue + those
    /// that arrive during the drain): the queue's depth as the loop finds it.
    pub queue_depth: Histogram,
    pub env_steps: IntCounter,
    pub replay_size: IntGauge,
    pub updates: IntCounterVec,
    pub update_duration: HistogramVec,
    pub loss: prometheus::GaugeVec,
    pub version: IntGaugeVec,
    pub policy_lag: Histogram,
    pub broadcast_bytes: IntCounter,
    pub actors_alive: IntGauge,
    /// 1 while the rate limiter holds the actors.
    pub held: IntGauge,
    pub episodes: IntCounter,
    pub episode_return: Histogram,
    pub eval_return: prometheus::Gauge,
    /// The greedy evaluation's perspective-shift cache: rows held, hits and misses so far.
    pub eval_cache: IntGaugeVec,
    pub actor_restarts: IntCounter,
    /// Wall seconds of the training loop, by stage ([`crate::run::Stage`]): where the learner's
    /// time goes in a real run, beside the updates themselves.
    pub loop_seconds: prometheus::CounterVec,
    /// TensorBoard batches not written to `RUN/tb/` ([`crate::tensorboard`]).
    pub tensorboard_errors: IntCounter,
}

impl LearnerMetrics {
    pub fn new() -> LearnerMetrics {
        let set = MetricSet::new("learner");
        let m = LearnerMetrics {
            received: set.counter("experience_received_total", "Experience tuples received and accepted"),
            batches: set.counter("batches_received_total", "Experience batches accepted"),
            rejected: set.counter_vec(
                "experience_rejected_total",
                "Experience messages rejected, by reason",
                &["reason"],
            ),
            lost: set.counter(
                "batches_lost_total",
                "Experience batches that will never come and that no actor said it dropped (an actor that lost its ledger)",
            ),
            dropped: set.counter(
                "batches_dropped_total",
                "Experience batches an actor dropped unacknowledged because its outbox was full",
            ),
            duplicates: set.counter(
                "batches_duplicate_total",
                "Experience batches received again (re-sent) that the learner already held",
            ),
            missing: set.gauge(
                "batches_missing",
                "Experience batches missing from the actors' sequences now, awaiting a re-send",
            ),
            replay_log: set.counter_vec(
                "replay_log_records_total",
                "Replay-log records: written, write_failed (not acknowledged, the actor re-sends), corrupt (skipped at load)",
                &["outcome"],
            ),
            replay_log_bytes: set.gauge("replay_log_bytes", "Bytes of the replay log on disk"),
            batch_bytes: set.histogram(
                "batch_bytes",
                "Size of received experience messages, bytes",
                prometheus::exponential_buckets(1024.0, 2.0, 16).unwrap(),
            ),
            queue_depth: set.histogram(
                "experience_queue_depth",
                "Experience messages waiting in the subscriber queue when the loop drained it (drains that found any)",
                prometheus::exponential_buckets(1.0, 2.0, 11).unwrap(),
            ),
            env_steps: set.counter("env_steps_total", "Environment steps received (one per tuple)"),
            replay_size: set.gauge("replay_size", "Tuples in replay"),
            updates: set.counter_vec("updates_total", "Gradient updates, by model", &["model"]),
            update_duration: set.histogram_vec(
                "update_duration_seconds",
                "Duration of one update, by model",
                &["model"],
                latency_buckets(),
            ),
            loss: set.float_gauge_vec("loss", "Last training loss, by model", &["model"]),
            version: set.gauge_vec("weights_version", "Weights version broadcast, by model", &["model"]),
            policy_lag: set.histogram(
                "policy_lag",
                "Learner DQN version minus the batch's behaviour version, in versions",
                vec![0.0, 1.0, 2.0, 3.0, 5.0, 10.0, 20.0, 50.0, 100.0],
            ),
            broadcast_bytes: set.counter("broadcast_bytes_total", "Weight bytes broadcast"),
            actors_alive: set.gauge("actors_alive", "Actors with a live liveliness token"),
            held: set.gauge(
                "actors_held",
                "1 while the rate limiter holds the actors (inserts ahead of the samples drawn)",
            ),
            episodes: set.counter("episodes_total", "Episodes reported by actors"),
            episode_return: set.histogram("episode_return", "Returns reported by actors", return_buckets()),
            eval_return: set
                .float_gauge("eval_return", "Mean greedy return on held-out seeds, last evaluation"),
            eval_cache: set.gauge_vec(
                "eval_cache_rows",
                "Greedy evaluation's perspective-shift cache (learner.eval_cache): rows held (kind=rows), answered from it (hit) and computed (miss) so far",
                &["kind"],
            ),
            actor_restarts: set.counter("actor_restarts_total", "Local actor processes restarted"),
            loop_seconds: set.float_counter_vec(
                "learner_loop_seconds_total",
                "Wall seconds of the training loop, by stage (experience, reports, pace, update, broadcast, housekeeping, idle)",
                &["stage"],
            ),
            tensorboard_errors: set.counter(
                "tensorboard_errors_total",
                "Batches of scalars not written to RUN/tb's TensorBoard event files (training goes on)",
            ),
            set,
        };
        for reason in proto::RejectReason::ALL {
            m.rejected.with_label_values(&[reason.label()]).inc_by(0);
        }
        for outcome in ["written", "write_failed", "corrupt"] {
            m.replay_log.with_label_values(&[outcome]).inc_by(0);
        }
        for model in proto::ModelId::ALL {
            m.updates.with_label_values(&[model.as_str()]).inc_by(0);
            m.version.with_label_values(&[model.as_str()]).set(0);
        }
        m
    }
}

impl Default for LearnerMetrics {
    fn default() -> Self {
        Self::new()
    }
}
