"""The point-mass U-maze of D4RL's ``maze2d-umaze-v1``: its map, its env, the waypoint controller
that made its data, and the geometry Figure 1 measures rollouts with. Plain MuJoCo and numpy.

Coordinates are D4RL's throughout: an observation is (x, y, vx, vy) = (qpos, qvel) of two slide
joints of a body that starts at (1.2, 1.2), while the wall of map cell (row w, column h) is a box
centred at (w + 1, h + 1). So cell (w, h) covers [w - 0.7, w + 0.3] x [h - 0.7, h + 0.3] in
observation coordinates, and a reset or goal "at cell (w, h)" is the point (w, h), 0.2 off the
cell's centre (D4RL's offset). The goal is cell (1, 1).

Physics (D4RL's ``maze_model.py``): a sphere of radius 0.1 and density 1000, slide joints with
damping 1, motors of gear 100 with controls in [-1, 1], timestep 0.01, Euler integration, no
gravity, qvel clipped to +-5 before each step. Reward: 1 when the next position is within 0.5 of
the goal, else 0 (sparse); episodes of 300 steps; it never terminates.

Gymnasium-Robotics' ``PointMaze_UMaze`` (Minari's ``D4RL/pointmaze/umaze-v2``) has the same map
and physics with cell (i, j) centred at (j - 2, 2 - i) and no offset; :func:`from_gymnasium_robotics`
maps its observations and actions to D4RL's (a rotation by 90 degrees and a shift).
"""

from __future__ import annotations

from collections import deque
from functools import cache

import gymnasium as gym
import numpy as np

from ocean_bench import OceanBenchError

TASK = "maze2d-umaze-v1"
ENV_ID = "OceanBenchPointMazeUMaze-v0"
#: D4RL's U_MAZE, rows top to bottom: # wall, G goal, O free
U_MAZE = ("#####", "#GOO#", "###O#", "#OOO#", "#####")
GOAL = np.array([1.0, 1.0])
GOAL_RADIUS = 0.5
EPISODE_STEPS = 300
MAX_SPEED = 5.0
#: D4RL's d4rl/infos.py reference scores of maze2d-umaze-v1 (random policy, the expert controller)
D4RL_REF_MIN, D4RL_REF_MAX = 23.85, 161.86
#: D4RL's waypoint controller: a = P (waypoint - position) + D velocity, clipped to [-1, 1]
P_GAIN, D_GAIN = 10.0, -1.0
#: a waypoint (and the goal) counts as reached within this distance, when the last step moved less
REACHED, STILL = 0.1, 0.1
#: std of the Gaussian action noise of the data (Minari's re-creation of D4RL's "noisy" data)
ACTION_NOISE = 0.5
#: Figure 1's regions: the goal's arm (row 1), the bridge cell (2, 3), the opposite arm (row 3)
REGIONS = {"goal_arm": ((1, 1), (1, 2), (1, 3)), "bridge": ((2, 3),), "opposite_arm": ((3, 1), (3, 2), (3, 3))}
#: side of the squares whose coverage Figure 1 counts
SQUARE = 0.25


def cells(kind: str = "free") -> list[tuple[int, int]]:
    """Map cells (row, column), sorted: ``free`` (goal included) or ``wall``."""
    want = (lambda c: c == "#") if kind == "wall" else (lambda c: c != "#")
    return [(w, h) for w, row in enumerate(U_MAZE) for h, c in enumerate(row) if want(c)]


def cell_of(xy: np.ndarray) -> np.ndarray:
    """(N, 2) positions -> (N, 2) int map cells (row, column) they lie in: floor(x + 0.7)."""
    return np.floor(np.asarray(xy, dtype=np.float64) + 0.7).astype(np.int64)


def in_world(xy: np.ndarray) -> np.ndarray:
    """(N, 2) -> (N,) bool: inside a free cell (not in a wall, not outside the map)."""
    c = cell_of(xy)
    rows, cols = len(U_MAZE), len(U_MAZE[0])
    inside = (c[:, 0] >= 0) & (c[:, 0] < rows) & (c[:, 1] >= 0) & (c[:, 1] < cols)
    free = np.zeros((rows, cols), bool)
    for w, h in cells():
        free[w, h] = True
    out = np.zeros(len(c), bool)
    out[inside] = free[c[inside, 0], c[inside, 1]]
    return out


def cell_counts(xy: np.ndarray) -> dict[tuple[int, int], int]:
    """{free cell: how many of the (N, 2) positions lie in it}, every free cell listed."""
    c = cell_of(xy)[in_world(xy)]
    return {(w, h): int(((c[:, 0] == w) & (c[:, 1] == h)).sum()) for w, h in cells()}


def region_of(xy: np.ndarray) -> np.ndarray:
    """(N, 2) -> (N,) object array: the :data:`REGIONS` name of each position's cell, or "outside"
    (in a wall or off the map)."""
    c = cell_of(xy)
    out = np.full(len(c), "outside", dtype=object)
    ok = in_world(xy)
    for name, members in REGIONS.items():
        for w, h in members:
            out[ok & (c[:, 0] == w) & (c[:, 1] == h)] = name
    return out


#: radius of the point mass: its centre stays this far from every wall
RADIUS = 0.1


@cache
def _reachable() -> tuple[tuple[int, int], ...]:
    lo = np.array([min(w for w, _ in cells()) - 0.7, min(h for _, h in cells()) - 0.7])
    hi = np.array([max(w for w, _ in cells()) + 0.3, max(h for _, h in cells()) + 0.3])
    fine = np.stack(np.meshgrid(*(np.arange(a + 0.005, b, 0.01) for a, b in zip(lo, hi)), indexing="ij"),
                    -1).reshape(-1, 2)
    ok = np.ones(len(fine), bool)
    for dx in (-RADIUS, 0.0, RADIUS):
        for dy in (-RADIUS, 0.0, RADIUS):
            ok &= in_world(fine + np.array([dx, dy]))
    return tuple(sorted({tuple(s) for s in np.floor(fine[ok] / SQUARE).astype(np.int64).tolist()}))


def reachable_squares() -> np.ndarray:
    """(S, 2) int indices (floor(x / SQUARE), floor(y / SQUARE)) of the squares the point mass's
    centre can reach: those holding a point of the free cells at least :data:`RADIUS` from every
    wall (checked on a 0.01 grid)."""
    return np.array(_reachable(), np.int64)


def square_coverage(xy: np.ndarray) -> float:
    """Share of :func:`reachable_squares` that some of the (N, 2) positions fall in."""
    squares = set(_reachable())
    hit = {tuple(s) for s in np.floor(np.asarray(xy, np.float64) / SQUARE).astype(np.int64).tolist()}
    return len(hit & squares) / len(squares)


def _wall_xml() -> str:
    return "".join(f'<geom name="wall_{w}_{h}" type="box" pos="{w + 1.0} {h + 1.0} 0" size="0.5 0.5 0.2" '
                   f'conaffinity="1"/>' for w, h in cells("wall"))


#: the MuJoCo model, written from D4RL's facts (module docstring)
MODEL_XML = f"""<mujoco model="point_maze_umaze">
  <compiler inertiafromgeom="true" angle="radian"/>
  <option timestep="0.01" gravity="0 0 0" iterations="20" integrator="Euler"/>
  <default>
    <joint damping="1" limited="false"/>
    <geom friction=".5 .1 .1" density="1000" margin="0.002" condim="1" contype="2" conaffinity="1"/>
  </default>
  <worldbody>
    <geom name="ground" size="40 40 0.25" pos="0 0 -0.1" type="plane" contype="1" conaffinity="0"/>
    <body name="particle" pos="1.2 1.2 0">
      <geom name="particle_geom" type="sphere" size="0.1" contype="1"/>
      <joint name="ball_x" type="slide" pos="0 0 0" axis="1 0 0"/>
      <joint name="ball_y" type="slide" pos="0 0 0" axis="0 1 0"/>
    </body>
    {_wall_xml()}
  </worldbody>
  <actuator>
    <motor joint="ball_x" ctrlrange="-1 1" ctrllimited="true" gear="100"/>
    <motor joint="ball_y" ctrlrange="-1 1" ctrllimited="true" gear="100"/>
  </actuator>
</mujoco>
"""


class PointMaze:
    """The bare simulator: ``reset_to(qpos, qvel)``, ``step(action) -> obs`` (4,) float64."""

    def __init__(self) -> None:
        import mujoco

        self._mj = mujoco
        self.model = mujoco.MjModel.from_xml_string(MODEL_XML)
        self.data = mujoco.MjData(self.model)

    def obs(self) -> np.ndarray:
        return np.concatenate([self.data.qpos, self.data.qvel])

    def reset_to(self, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
        self._mj.mj_resetData(self.model, self.data)
        self.data.qpos[:] = qpos
        self.data.qvel[:] = qvel
        self._mj.mj_forward(self.model, self.data)
        return self.obs()

    def step(self, action: np.ndarray) -> np.ndarray:
        """Clip the action to [-1, 1] and qvel to +-5, then one MuJoCo step."""
        self.data.qvel[:] = np.clip(self.data.qvel, -MAX_SPEED, MAX_SPEED)
        self._mj.mj_forward(self.model, self.data)
        self.data.ctrl[:] = np.clip(action, -1.0, 1.0)
        self._mj.mj_step(self.model, self.data)
        return self.obs()


def random_start(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """D4RL's reset: a uniformly drawn free cell + U(-0.1, 0.1), velocity N(0, 0.1^2)."""
    free = cells()
    cell = np.array(free[rng.integers(len(free))], np.float64)
    return cell + rng.uniform(-0.1, 0.1, 2), rng.standard_normal(2) * 0.1


class PointMazeEnv(gym.Env):
    """D4RL's maze2d-umaze-v1 as a Gymnasium env: goal (1, 1), sparse reward, never terminates (the
    300-step limit is the registration's TimeLimit)."""

    metadata = {"render_modes": []}
    #: named like Gymnasium's MuJoCo envs' model path (``EvalEnv.model_file`` records it)
    fullpath = "point_maze_umaze.xml"

    def __init__(self) -> None:
        self.sim = PointMaze()
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (4,), np.float64)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        return self.sim.reset_to(*random_start(self.np_random)), {}

    def step(self, action):
        obs = self.sim.step(np.asarray(action, np.float64))
        reward = float(np.linalg.norm(obs[:2] - GOAL) <= GOAL_RADIUS)
        return obs, reward, False, False, {}


def register() -> None:
    """Register :data:`ENV_ID` with Gymnasium (once)."""
    if ENV_ID not in gym.registry:
        gym.register(ENV_ID, entry_point="ocean_bench.maze:PointMazeEnv", max_episode_steps=EPISODE_STEPS)


register()


@cache
def _next_cell(target: tuple[int, int]) -> dict[tuple[int, int], tuple[int, int]]:
    """{cell: the next cell on a shortest 4-neighbour path to ``target``} (breadth first search)."""
    free = set(cells())
    nxt, todo = {target: target}, deque([target])
    while todo:
        c = todo.popleft()
        for d in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            n = (c[0] + d[0], c[1] + d[1])
            if n in free and n not in nxt:
                nxt[n] = c
                todo.append(n)
    return nxt


class WaypointController:
    """D4RL's waypoint controller: on a new target cell, the shortest grid path from the current cell
    to it, each intermediate waypoint the cell minus U(0, 0.2) per coordinate; a PD law
    a = 10 (waypoint - position) - 1 velocity, clipped to [-1, 1]; a waypoint is passed when within
    0.1 and the last step moved less than 0.1; the target is reached likewise."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self.target: tuple[int, int] | None = None
        self.waypoints: list[np.ndarray] = []
        self.index = 0
        self.prev = np.zeros(2)

    def _plan(self, position: np.ndarray, target: tuple[int, int]) -> None:
        start = tuple(int(v) for v in np.round(position))
        nxt = _next_cell(target)
        if start not in nxt:  # rounding left the free cells (near a wall corner): the nearest free cell
            start = min(nxt, key=lambda c: np.hypot(c[0] - position[0], c[1] - position[1]))
        path, c = [], start
        while c != target:
            c = nxt[c]
            path.append(c)
        self.waypoints = [np.array(c, np.float64) - (0.0 if c == target else self.rng.uniform(size=2) * 0.2)
                          for c in path] or [np.array(target, np.float64)]
        self.index, self.prev, self.target = 0, np.array(start, np.float64), target

    def act(self, position: np.ndarray, velocity: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, bool]:
        """(action (2,), whether the target is reached)."""
        cell = tuple(int(v) for v in np.round(target))
        if cell != self.target:
            self._plan(position, cell)
        goal = np.array(self.target, np.float64)
        moved = np.linalg.norm(self.prev - position)
        solved = np.linalg.norm(position - goal) < REACHED and moved < STILL
        wp = goal if solved else self.waypoints[self.index]
        action = P_GAIN * (wp - position) + D_GAIN * velocity
        if not solved and np.linalg.norm(position - wp) < REACHED and moved < STILL:
            self.index = min(self.index + 1, len(self.waypoints) - 1)
        self.prev = position
        return np.clip(action, -1.0, 1.0), solved


def random_goal(rng: np.random.Generator) -> np.ndarray:
    """D4RL's ``set_target``: a uniformly drawn free cell + U(-0.1, 0.1)."""
    free = cells()
    return np.array(free[rng.integers(len(free))], np.float64) + rng.uniform(-0.1, 0.1, 2)


def goal_reward(obs: np.ndarray) -> np.ndarray:
    """(N, >= 2) -> (N,) float32: 1 where the position is within 0.5 of the goal (1, 1)."""
    return (np.linalg.norm(np.asarray(obs)[:, :2] - GOAL, axis=1) <= GOAL_RADIUS).astype(np.float32)


def generate(size: int, seed: int = 0, progress=None) -> dict[str, np.ndarray]:
    """D4RL's maze2d recipe, as one continuous run of ``size`` steps: the waypoint controller steers to
    a goal (a random free cell), with N(0, 0.5^2) action noise, clipped; a new goal is drawn when it
    is reached or after 300 steps, with no reset. Fields (N rows): observations, actions,
    next_observations (the true successor), rewards (against the fixed goal (1, 1), of the *current*
    observation, as D4RL's file), terminals (all False), timeouts (the goal switches) and goals (the
    goal each step steers to). numpy's Generator(``seed``) draws everything."""
    rng = np.random.default_rng(seed)
    sim, ctrl = PointMaze(), WaypointController(rng)
    obs_buf = np.empty((size + 1, 4), np.float64)
    act_buf = np.empty((size, 2), np.float64)
    goal_buf = np.empty((size, 2), np.float64)
    switch = np.zeros(size, bool)
    obs = sim.reset_to(*random_start(rng))
    goal, t = random_goal(rng), 0
    for i in range(size):
        obs_buf[i], goal_buf[i] = obs, goal
        act, reached = ctrl.act(obs[:2], obs[2:], goal)
        act = np.clip(act + rng.standard_normal(2) * ACTION_NOISE, -1.0, 1.0)
        act_buf[i] = act
        obs = sim.step(act)
        t += 1
        if reached or t >= EPISODE_STEPS:
            switch[i] = True
            goal, t = random_goal(rng), 0
        if progress is not None and (i + 1) % 1000 == 0:
            progress(1000)
    obs_buf[size] = obs
    observations = obs_buf[:-1].astype(np.float32)
    return {"observations": observations, "actions": act_buf.astype(np.float32),
            "next_observations": obs_buf[1:].astype(np.float32), "rewards": goal_reward(observations),
            "terminals": np.zeros(size, bool), "timeouts": switch, "goals": goal_buf.astype(np.float32)}


def reference_returns(policy: str, episodes: int, seed: int = 0) -> np.ndarray:
    """(episodes,) returns on :class:`PointMazeEnv` (300 steps, seeds ``seed + i``): ``random``
    (uniform actions from numpy's Generator(seed + i)) or ``controller`` (the waypoint controller to
    the goal, noise-free, planned afresh every episode)."""
    if policy not in ("random", "controller"):
        raise OceanBenchError(f"reference policy must be random or controller, got {policy!r}")
    env = gym.make(ENV_ID)
    out = np.zeros(episodes)
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        rng, ctrl = np.random.default_rng(seed + i), WaypointController(np.random.default_rng(seed + i))
        done = False
        while not done:
            act = rng.uniform(-1, 1, 2) if policy == "random" else ctrl.act(obs[:2], obs[2:], GOAL)[0]
            obs, r, term, trunc, _ = env.step(act)
            out[i] += r
            done = term or trunc
    env.close()
    return out


def from_gymnasium_robotics(obs: np.ndarray, actions: np.ndarray | None = None):
    """Gymnasium-Robotics' PointMaze (x, y, vx, vy) (N, 4) -> D4RL's: cell (i, j) is centred at
    (j - 2, 2 - i) there and at (i - 0.2, j - 0.2) here, so x = 1.8 - y', y = 1.8 + x', vx = -vy',
    vy = vx'. Actions (force along its x and y) rotate the same way: a = (-a'_y, a'_x). Returns obs,
    or (obs, actions) when ``actions`` (N, 2) is given."""
    o = np.asarray(obs)
    out = np.stack([1.8 - o[:, 1], 1.8 + o[:, 0], -o[:, 3], o[:, 2]], axis=1).astype(o.dtype)
    if actions is None:
        return out
    a = np.asarray(actions)
    return out, np.stack([-a[:, 1], a[:, 0]], axis=1).astype(a.dtype)


#: Gymnasium-Robotics' U_MAZE map (1 wall, 0 free), as its env spec's ``maze_map`` records it
GR_U_MAZE = [[1, 1, 1, 1, 1], [1, 0, 0, 0, 1], [1, 1, 1, 0, 1], [1, 0, 0, 0, 1], [1, 1, 1, 1, 1]]


def gr_map_problem(spec: dict | None) -> str | None:
    """Why a Minari env spec ({"id", "kwargs"}) is not Gymnasium-Robotics' PointMaze U-maze, or None."""
    if spec is None:
        return "metadata.json records no env_spec (a PointMaze_UMaze-v* env is needed)"
    name = spec["id"].rsplit("/", 1)[-1].split(":")[-1]
    if not name.startswith("PointMaze_UMaze-v"):
        return f"its env is {spec['id']}, not PointMaze_UMaze-v* (another maze?)"
    maze_map = spec["kwargs"].get("maze_map")
    if maze_map is not None:
        if not isinstance(maze_map, list) or not all(isinstance(row, list) for row in maze_map):
            return f"its maze_map {str(maze_map)[:60]} is not a list of rows (of 1 for a wall, 0 for free)"
        walls = [[1 if v == 1 or v == "1" else 0 for v in row] for row in maze_map]
        if walls != GR_U_MAZE:
            return f"its maze_map {maze_map} is not the U-maze {GR_U_MAZE}"
    return None
