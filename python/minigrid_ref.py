"""Replays layouts and action sequences in the real MiniGrid package (the differential reference).

Reads JSON lines from stdin, one case each:
  {"width", "height", "cells": [[x, y, kind, color, state, contains_kind|null, contains_color|null], ...],
   "agent": [x, y, dir], "view": N, "see_through": bool, "max_steps": N, "actions": [ids 0-6]}
Writes one JSON line per case: the list of step records in the shape of `gridworld replay`.
"""

import json
import sys

from minigrid.core.constants import IDX_TO_COLOR, IDX_TO_OBJECT
from minigrid.core.grid import Grid
from minigrid.core.mission import MissionSpace
from minigrid.core.world_object import Ball, Box, Door, Floor, Goal, Key, Lava, Wall
from minigrid.minigrid_env import MiniGridEnv


def make_object(kind, color, state=0, contains=None):
    name, col = IDX_TO_OBJECT[kind], IDX_TO_COLOR[color]
    if name == "wall":
        return Wall(col)
    if name == "floor":
        return Floor(col)
    if name == "goal":
        obj = Goal()
        obj.color = col
        return obj
    if name == "lava":
        obj = Lava()
        obj.color = col
        return obj
    if name == "door":
        return Door(col, is_open=(state == 0), is_locked=(state == 2))
    if name == "key":
        return Key(col)
    if name == "ball":
        return Ball(col)
    if name == "box":
        return Box(col, contains=contains)
    raise ValueError(f"cannot place {name}")


class LayoutEnv(MiniGridEnv):
    def __init__(self, case):
        self.case = case
        super().__init__(
            mission_space=MissionSpace(mission_func=lambda: "replay"),
            width=case["width"],
            height=case["height"],
            max_steps=case["max_steps"],
            see_through_walls=case["see_through"],
            agent_view_size=case["view"],
        )

    def _gen_grid(self, width, height):
        self.grid = Grid(width, height)
        for x, y, kind, color, state, ck, cc in self.case["cells"]:
            inner = make_object(ck, cc) if ck is not None else None
            self.grid.set(x, y, make_object(kind, color, state, inner))
        ax, ay, ad = self.case["agent"]
        self.agent_pos = (ax, ay)
        self.agent_dir = ad
        self.mission = "replay"


def record(step, action, obs, env, reward, terminated, truncated):
    return {
        "step": step,
        "action": action,
        "image": obs["image"].tolist(),
        "direction": int(obs["direction"]),
        "agent_pos": [int(env.agent_pos[0]), int(env.agent_pos[1])],
        "reward": float(reward),
        "terminated": bool(terminated),
        "truncated": bool(truncated),
    }


def run(case):
    env = LayoutEnv(case)
    obs, _ = env.reset(seed=0)
    out = [record(0, None, obs, env, 0.0, False, False)]
    for k, a in enumerate(case["actions"]):
        obs, reward, terminated, truncated, _ = env.step(a)
        out.append(record(k + 1, a, obs, env, reward, terminated, truncated))
    return out


def main():
    for line in sys.stdin:
        if line.strip():
            sys.stdout.write(json.dumps(run(json.loads(line))) + "\n")
    sys.stdout.flush()


if __name__ == "__main__":
    main()
