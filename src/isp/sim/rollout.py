"""One scripted-expert episode recorded in robomimic's per-step layout."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from isp.sim.env import IMAGE_KEY, SimEnv, pose_to_action, to_env_action
from isp.sim.experts import make_expert
from isp.sim.experts.base import OPEN
from isp.sim.pushes import PushConfig, Pusher

# robomimic observation key -> robosuite observation key (None: computed here)
OBS_KEYS: dict[str, str] = {
    IMAGE_KEY: IMAGE_KEY,
    "robot0_eef_pos": "robot0_eef_pos",
    # the grip-site (controller-frame) orientation, the frame the absolute actions use and the
    # frame SimEnv gives policies as ``eef_quat``; robosuite's hand-body quaternion is kept apart
    "robot0_eef_quat": "robot0_eef_quat_site",
    "robot0_eef_quat_hand": "robot0_eef_quat",
    "robot0_gripper_qpos": "robot0_gripper_qpos",
    "robot0_joint_pos": "robot0_joint_pos",
    "object": "object-state",
}


@dataclass
class Episode:
    """A recorded episode: obs/<robomimic key> (T, ...), actions (T, 7), actions_10d (T, 10),
    states (T, S), rewards (T,), dones (T,), plus the seed and model-level task state.
    ``push_offsets`` (T, 3): what was added to each step's commanded position when it was executed
    (zero when not pushed; None: demos without pushes); the recorded actions are the expert's own
    commands either way.

    ``final_obs/<key>`` (...) is the observation after the last action, so robomimic's
    ``next_obs[t] = obs[t + 1]`` for t < T - 1 and ``next_obs[T - 1] = final_obs``."""

    seed: int
    success: bool
    obs: dict[str, np.ndarray]
    actions: np.ndarray
    actions_10d: np.ndarray
    states: np.ndarray
    rewards: np.ndarray
    dones: np.ndarray
    task_state: dict[str, np.ndarray] = field(default_factory=dict)
    final_obs: dict[str, np.ndarray] = field(default_factory=dict)
    seconds: float = 0.0
    push_offsets: np.ndarray | None = None

    @property
    def num_samples(self) -> int:
        return int(self.actions.shape[0])


def _observation(robosuite_obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """One step's observation under robomimic keys: images stay uint8, the rest float64 copies."""
    values = {}
    for key, source in OBS_KEYS.items():
        if source in robosuite_obs:
            value = np.array(robosuite_obs[source])
            values[key] = value if value.dtype == np.uint8 else value.astype(np.float64)
    return values


def move_hand(env: SimEnv, offset: np.ndarray, max_steps: int = 40, tol: float = 0.002) -> dict[str, np.ndarray]:
    """Drive the grip site by ``offset`` (3,) metres at a fixed orientation with the gripper open until it
    is within ``tol`` of the target and still (or ``max_steps``); returns the last frame."""
    start, rotation = env.eef_pose()
    target = pose_to_action(start + np.asarray(offset, dtype=np.float64), rotation, OPEN)
    frame, previous = env.frame(), start
    for _ in range(max_steps):
        frame = env.step(target)[0]
        pos, _ = env.eef_pose()
        if np.linalg.norm(pos - target[:3]) < tol and np.linalg.norm(pos - previous) < tol / 4:
            break
        previous = pos
    return frame


def record_expert_episode(
    env: SimEnv, seed: int, expert=None, steps_after_success: int = 0, pushes: PushConfig | None = None
) -> Episode:
    """Run the task's scripted expert from ``seed`` until success or the horizon, recording every step
    (the observation and state BEFORE each action, as robomimic does).

    With ``steps_after_success = k > 0`` the expert goes on for k more steps once the task first
    succeeds (a lift keeps lifting), so that a policy also learns what follows the success condition
    instead of windows padded with the action at the threshold; the episode counts as a success only
    if the task is still solved at its last step. ``dones`` is 1 from the first success on.

    ``pushes`` (enabled): the executed command is pushed off the expert's path now and then and the
    expert's own command is recorded, and with a start offset the hand is first moved (unrecorded) to
    a random pose near its reset pose (:mod:`isp.sim.pushes`), all drawn from the episode's seed."""
    import time

    if steps_after_success < 0:
        raise ValueError(f"steps_after_success must be >= 0, got {steps_after_success}")
    start = time.perf_counter()
    expert = expert if expert is not None else make_expert(env)
    frame = env.reset(seed=seed)
    task_state = env.task_state()
    pusher = Pusher(pushes, seed) if pushes is not None and pushes.enabled else None
    if pusher is not None and pushes.start_offset_m > 0.0:
        frame = move_hand(env, pusher.start_offset())
    expert.reset()
    obs_steps: dict[str, list[np.ndarray]] = {k: [] for k in OBS_KEYS}
    actions, actions10, states, rewards, dones, offsets = [], [], [], [], [], []
    held: list[tuple[np.ndarray, np.ndarray]] = []  # the rest of the current push
    success, reached = False, False
    remaining = None  # steps still to record after the first success
    for _ in range(env.horizon + steps_after_success):
        for key, value in _observation(env.last_obs).items():
            obs_steps[key].append(value)
        states.append(env.get_state())
        if held:  # inside a push: the expert waits, its command is pushed
            action, offset = held.pop()
        else:
            action, offset = np.asarray(expert.act(frame), dtype=np.float64), np.zeros(3)
            push = pusher.draw(expert.gripper_command == OPEN) if pusher is not None else None
            if push is not None:
                offset = push.offset
                held = [(action, offset)] * (push.steps - 1)
        offsets.append(offset)
        executed = action.copy()
        executed[:3] += offset
        frame, reward, done, info = env.step(executed)
        actions.append(to_env_action(action))
        actions10.append(action)
        rewards.append(reward)
        success = info["success"]
        reached = reached or success
        dones.append(int(reached))
        if reached:
            remaining = steps_after_success if remaining is None else remaining - 1
            if remaining <= 0:
                break
        elif done:
            break
    actions7 = np.asarray(actions, dtype=np.float64)
    return Episode(
        seed=int(seed),
        success=bool(success),
        obs={k: np.stack(v) for k, v in obs_steps.items() if v},
        actions=actions7,
        actions_10d=np.asarray(actions10),
        states=np.asarray(states),
        rewards=np.asarray(rewards, dtype=np.float64),
        dones=np.asarray(dones, dtype=np.int64),
        task_state=task_state,
        final_obs=_observation(env.last_obs),
        seconds=time.perf_counter() - start,
        push_offsets=np.asarray(offsets, dtype=np.float64).reshape(-1, 3) if pusher is not None else None,
    )
