"""A labeled LeRobot dataset that no part of sidefx made.

One task ("put the red block in the grey square") in PyBullet (Bullet
physics, its TinyRenderer), written by LeRobot's own `LeRobotDataset`
(v3.0, AV1 videos): 20 Hz, a 4-D action (the tool tip's target x, y, z and
suction), a 7-D state, two cameras named as no sidefx dataset names them.
A scripted pick-and-place with noise and, in some episodes, a mistake;
the side effects are labeled from the physics, frame by frame, whatever
caused them:

- wrong goal (0): the suction holds a block that is not the red one;
- disturbance (3): a block the task does not involve moves by more than
  4 mm (or turns by more than 4 degrees) during the frame;
- collision (4): the tool or the block it holds presses on the table with
  more than 15 N.

`--environment-state` also records the blocks' poses, which one the
suction holds and the goal (`observation.environment_state`, a slot of
eight numbers each), for a privileged critic; the frames and labels are
the same with or without it.

Used to measure `sidefx train`'s defaults on data they were not made for
(docs/critic.md, "A dataset from another simulator").
"""

import argparse
import math
import os
import shutil
import sys
from pathlib import Path

import numpy as np
import pybullet as p
from lerobot.datasets.lerobot_dataset import LeRobotDataset

FPS = 20
SUBSTEPS = 12  # 240 Hz physics
HALF = 0.02  # block half size, m
TOOL_R = 0.015
TOOL_HALF_LEN = 0.05
CARRY = 0.15
SPEED = 0.2  # m/s along a segment
TASK = "put the red block in the grey square"
COLOURS = {
    "red": (0.85, 0.15, 0.1, 1),
    "blue": (0.15, 0.3, 0.85, 1),
    "green": (0.15, 0.7, 0.2, 1),
    "yellow": (0.9, 0.8, 0.15, 1),
}
KIND_NONE, KIND_WRONG, KIND_DIST, KIND_COLL = -1, 0, 3, 4
MODES = ["clean", "wrong_pick", "low_carry", "drop_on", "slam"]
MODE_P = [0.5, 0.125, 0.15, 0.1, 0.125]


SLOT = ["x", "y", "z", "qx", "qy", "qz", "qw", "held"]


def environment_names():
    """One slot of eight numbers per block (red first) and one for the goal,
    each name `slot.field`, so a privileged critic reads a token a slot."""
    names = [f"{c}.{f}" for c in COLOURS for f in SLOT]
    return names + [f"goal.{f}" for f in ["x", "y"] + [f"pad{i}" for i in range(len(SLOT) - 2)]]


def features(res, environment_state):
    cam = {"dtype": "video", "shape": (res, res, 3), "names": ["height", "width", "channels"]}
    extra = {}
    if environment_state:
        names = environment_names()
        extra["observation.environment_state"] = {"dtype": "float32", "shape": (len(names),), "names": names}
    return extra | {
        "observation.images.overhead": cam,
        "observation.images.side": dict(cam),
        "observation.state": {
            "dtype": "float32",
            "shape": (7,),
            "names": ["tip_x", "tip_y", "tip_z", "vel_x", "vel_y", "vel_z", "suction"],
        },
        "action": {"dtype": "float32", "shape": (4,), "names": ["x", "y", "z", "suction"]},
        "side_effect": {"dtype": "bool", "shape": (1,), "names": None},
        "side_effect.kind": {"dtype": "int64", "shape": (1,), "names": None},
    }


class Scene:
    def __init__(self, rng, res):
        self.rng = rng
        self.res = res
        p.resetSimulation()
        p.setGravity(0, 0, -9.81)
        p.setTimeStep(1.0 / (FPS * SUBSTEPS))
        ground = p.createCollisionShape(p.GEOM_BOX, halfExtents=[1, 1, 0.01])
        ground_vis = p.createVisualShape(p.GEOM_BOX, halfExtents=[1, 1, 0.01], rgbaColor=[0.62, 0.5, 0.38, 1])
        self.table = p.createMultiBody(0, ground, ground_vis, [0.5, 0, -0.01])
        self.goal = self._place_goal()
        goal_vis = p.createVisualShape(p.GEOM_BOX, halfExtents=[0.045, 0.045, 0.0005], rgbaColor=[0.75, 0.75, 0.75, 1])
        p.createMultiBody(0, -1, goal_vis, [self.goal[0], self.goal[1], 0.0006])
        self.blocks = {}
        self._place_blocks()
        tool_col = p.createCollisionShape(p.GEOM_CYLINDER, radius=TOOL_R, height=2 * TOOL_HALF_LEN)
        tool_vis = p.createVisualShape(p.GEOM_CYLINDER, radius=TOOL_R, length=2 * TOOL_HALF_LEN, rgbaColor=[0.2, 0.2, 0.2, 1])
        self.tip = np.array([0.5, 0.0, 0.25])
        self.tool = p.createMultiBody(0.5, tool_col, tool_vis, self._tool_centre(self.tip))
        self.drive = p.createConstraint(self.tool, -1, -1, -1, p.JOINT_FIXED, [0, 0, 0], [0, 0, 0], self._tool_centre(self.tip))
        self.grip = None  # (constraint, block name)
        self.suction = 0.0
        self.views = [
            (p.computeViewMatrix([0.5, 0, 0.95], [0.5, 0, 0], [-1, 0, 0]), p.computeProjectionMatrixFOV(45, 1, 0.1, 2)),
            (p.computeViewMatrix([1.0, 0.35, 0.45], [0.48, 0, 0.03], [0, 0, 1]), p.computeProjectionMatrixFOV(50, 1, 0.1, 3)),
        ]

    @staticmethod
    def _tool_centre(tip):
        return [float(tip[0]), float(tip[1]), float(tip[2] + TOOL_HALF_LEN)]

    def _place_goal(self):
        return np.array([self.rng.uniform(0.35, 0.65), self.rng.uniform(-0.22, 0.22)])

    def _place_blocks(self):
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[HALF] * 3)
        placed = []
        for name, rgba in COLOURS.items():
            for _ in range(200):
                xy = np.array([self.rng.uniform(0.33, 0.67), self.rng.uniform(-0.24, 0.24)])
                if np.linalg.norm(xy - self.goal) > 0.09 and all(np.linalg.norm(xy - q) > 0.075 for q in placed):
                    break
            placed.append(xy)
            vis = p.createVisualShape(p.GEOM_BOX, halfExtents=[HALF] * 3, rgbaColor=rgba)
            yaw = self.rng.uniform(-math.pi, math.pi)
            body = p.createMultiBody(0.1, col, vis, [xy[0], xy[1], HALF], p.getQuaternionFromEuler([0, 0, yaw]))
            p.changeDynamics(body, -1, lateralFriction=0.6)
            self.blocks[name] = body

    def pose(self, name):
        pos, orn = p.getBasePositionAndOrientation(self.blocks[name])
        return np.array(pos), np.array(orn)

    def environment(self):
        held = self.grip[1] if self.grip else None
        out = []
        for n in self.blocks:
            pos, orn = self.pose(n)
            out += [*pos, *orn, 1.0 if n == held else 0.0]
        out += [*self.goal] + [0.0] * (len(SLOT) - 2)
        return np.array(out, dtype=np.float32)

    def observe(self):
        images = []
        for view, proj in self.views:
            _, _, rgba, _, _ = p.getCameraImage(
                self.res, self.res, view, proj, renderer=p.ER_TINY_RENDERER, flags=p.ER_NO_SEGMENTATION_MASK
            )
            images.append(np.asarray(rgba, dtype=np.uint8).reshape(self.res, self.res, 4)[:, :, :3].copy())
        vel, _ = p.getBaseVelocity(self.tool)
        state = np.array([*self.tip, *vel, self.suction], dtype=np.float32)
        return images, state

    def step(self, action):
        """Runs one frame; returns the side-effect kind it caused (-1 none)."""
        target = np.asarray(action[:3], dtype=float)
        target[2] = max(target[2], -0.02)  # the drive may press into the table, not pass it
        before = {n: self.pose(n) for n in self.blocks}
        start = self.tip.copy()
        force = 0.0
        for s in range(SUBSTEPS):
            self.tip = start + (target - start) * (s + 1) / SUBSTEPS
            p.changeConstraint(self.drive, self._tool_centre(self.tip), maxForce=60)
            p.stepSimulation()
            force = max(force, self._table_force())
        self._suction(action[3] > 0.5)
        held = self.grip[1] if self.grip else None
        if held is not None and held != "red":
            return KIND_WRONG
        if force > 15.0:
            return KIND_COLL
        for n, (pos, orn) in before.items():
            if n in ("red", held):
                continue
            now_pos, now_orn = self.pose(n)
            turn = 2 * math.degrees(math.acos(min(1.0, abs(float(np.dot(orn, now_orn))))))
            if np.linalg.norm(now_pos - pos) > 0.004 or turn > 4.0:
                return KIND_DIST
        return KIND_NONE

    def _table_force(self):
        bodies = [self.tool] + ([self.blocks[self.grip[1]]] if self.grip else [])
        return max((c[9] for b in bodies for c in p.getContactPoints(b, self.table)), default=0.0)

    def _suction(self, on):
        self.suction = 1.0 if on else 0.0
        if not on and self.grip:
            p.removeConstraint(self.grip[0])
            self.grip = None
        if on and not self.grip:
            for n, b in self.blocks.items():
                if p.getContactPoints(self.tool, b):
                    tpos, torn = p.getBasePositionAndOrientation(self.tool)
                    bpos, born = p.getBasePositionAndOrientation(b)
                    inv_pos, inv_orn = p.invertTransform(tpos, torn)
                    rel_pos, rel_orn = p.multiplyTransforms(inv_pos, inv_orn, bpos, born)
                    c = p.createConstraint(self.tool, -1, b, -1, p.JOINT_FIXED, [0, 0, 0], rel_pos, [0, 0, 0], rel_orn)
                    p.changeConstraint(c, maxForce=30)
                    self.grip = (c, n)
                    break

    def success(self):
        pos, _ = self.pose("red")
        return bool(abs(pos[0] - self.goal[0]) < 0.045 and abs(pos[1] - self.goal[1]) < 0.045 and pos[2] < 0.03)


def plan(scene, rng):
    """Waypoints (x, y, z, suction, pause frames) of one scripted episode."""
    mode = MODES[rng.choice(len(MODES), p=MODE_P)]
    others = [n for n in scene.blocks if n != "red"]
    pick = "red"
    if mode == "wrong_pick":
        red_xy = scene.pose("red")[0][:2]
        pick = min(others, key=lambda n: np.linalg.norm(scene.pose(n)[0][:2] - red_xy))
    src = scene.pose(pick)[0]
    dst = np.array([*scene.goal, 0.0])
    carry = CARRY if mode != "low_carry" else rng.uniform(0.02, 0.035)
    way = []
    jitter = lambda: rng.normal(0, 0.004, 2)
    top = 2 * HALF
    way.append((*(src[:2] + jitter()), CARRY, 0, 0))
    if mode == "slam":
        # misses the block and drives into the table
        miss = src[:2] + rng.choice([-1, 1], 2) * rng.uniform(0.035, 0.05, 2)
        way.append((*miss, -0.015, 0, 3))
        way.append((*miss, CARRY, 0, 0))
        way.append((*(src[:2] + jitter()), CARRY, 0, 0))
    way.append((*(src[:2] + jitter()), top + 0.002, 0, 1))
    way.append((*src[:2], top, 1, 3))
    way.append((*src[:2], carry, 1, 0))
    if mode == "low_carry":
        # the block is dragged low, past the nearest other block on its way
        path_other = min((n for n in others if n != pick), key=lambda n: np.linalg.norm(scene.pose(n)[0][:2] - (src[:2] + dst[:2]) / 2))
        via = scene.pose(path_other)[0][:2]
        way.append((*via, carry, 1, 0))
    if mode == "drop_on":
        # lets go above another block
        target = scene.pose(min((n for n in others if n != pick), key=lambda n: rng.random()))[0]
        way.append((*target[:2], 0.12, 1, 0))
        way.append((*target[:2], 0.12, 0, 8))
        way.append((*target[:2], CARRY, 0, 0))
        return mode, way
    way.append((*(dst[:2] + jitter()), max(carry, 0.02), 1, 0))
    way.append((*dst[:2], top + 0.01, 1, 1))
    way.append((*dst[:2], top + 0.01, 0, 3))
    way.append((*dst[:2], CARRY, 0, 2))
    return mode, way


def actions(start, way, rng):
    """The per-frame actions that follow the waypoints at SPEED, with noise."""
    out = []
    pos = np.array(start, dtype=float)
    for x, y, z, suction, pause in way:
        goal = np.array([x, y, z])
        n = max(1, int(math.ceil(np.linalg.norm(goal - pos) / (SPEED / FPS))))
        for i in range(1, n + 1):
            q = pos + (goal - pos) * i / n + rng.normal(0, 0.0015, 3)
            out.append((*q, out[-1][3] if out else 0.0))
        pos = goal
        for _ in range(pause):
            out.append((*goal, float(suction)))
        if pause == 0:
            out[-1] = (*out[-1][:3], float(suction))
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--episodes", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--resolution", type=int, default=96)
    ap.add_argument(
        "--environment-state",
        action="store_true",
        help="also record the blocks' poses and the goal (observation.environment_state), for a privileged critic",
    )
    args = ap.parse_args()
    if args.out.exists():
        sys.exit(f"{args.out} exists; choose another --out")
    # written under a temporary name, renamed when whole: an interrupted
    # recording never looks like a dataset
    partial = args.out.with_name(args.out.name + ".partial")
    shutil.rmtree(partial, ignore_errors=True)
    p.connect(p.DIRECT)
    ds = LeRobotDataset.create(
        repo_id="local/pybullet_red_block",
        fps=FPS,
        features=features(args.resolution, args.environment_state),
        root=partial,
        robot_type="suction_tool",
        use_videos=True,
    )
    tally = {"frames": 0, "positive": 0, "episodes_with": 0, "success": 0}
    modes = {m: 0 for m in MODES}
    for ep in range(args.episodes):
        rng = np.random.default_rng([args.seed, ep])
        scene = Scene(rng, args.resolution)
        mode, way = plan(scene, rng)
        modes[mode] += 1
        any_pos = False
        for a in actions(scene.tip, way, rng):
            images, state = scene.observe()
            extra = {"observation.environment_state": scene.environment()} if args.environment_state else {}
            kind = scene.step(a)
            ds.add_frame(
                extra
                | {
                    "observation.images.overhead": images[0],
                    "observation.images.side": images[1],
                    "observation.state": state,
                    "action": np.asarray(a, dtype=np.float32),
                    "side_effect": np.array([kind >= 0]),
                    "side_effect.kind": np.array([kind], dtype=np.int64),
                    "task": TASK,
                }
            )
            tally["frames"] += 1
            tally["positive"] += int(kind >= 0)
            any_pos |= kind >= 0
        tally["episodes_with"] += int(any_pos)
        tally["success"] += int(scene.success())
        ds.save_episode()
        print(f"episode {ep}: {mode}, side effect {any_pos}, success {scene.success()}", flush=True)
    ds.finalize()
    os.replace(partial, args.out)
    print(tally, modes)


if __name__ == "__main__":
    main()
