"""Reads TensorBoard event directories with TensorBoard's own reader (EventAccumulator, every
scalar kept: no reservoir sampling) and prints one JSON object: for each directory named on the
command line, {tag: [[step, value, wall_time], ...]} in the order the reader returns them.

tblog's tests and the system test `learner_and_two_actors_train_over_zenoh` check the learner's
event files with it.
"""

import json
import sys

from tensorboard.backend.event_processing import event_accumulator as ea


def read(logdir):
    acc = ea.EventAccumulator(logdir, size_guidance={ea.SCALARS: 0})
    acc.Reload()
    return {tag: [[e.step, e.value, e.wall_time] for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


if __name__ == "__main__":
    json.dump({d: read(d) for d in sys.argv[1:]}, sys.stdout)
