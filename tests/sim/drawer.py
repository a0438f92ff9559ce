"""Put an object into the drawer of a cabinet task (HammerCleanup, MugCleanup) and let it settle."""

import numpy as np


def place_in_drawer(env, joint: str, drawer_q: float, local, quat_wxyz, settle_steps: int) -> None:
    """Drawer slide at ``drawer_q``; the free ``joint``'s body at ``local`` (3,) in the drawer frame with
    orientation ``quat_wxyz`` (world); then hold the arm still for ``settle_steps`` steps."""
    e = env.robosuite_env
    sim = e.sim
    sim.data.qpos[e.drawer_qpos_addr] = drawer_q
    sim.forward()
    pos = np.array(sim.data.body_xpos[e.drawer_body_id])
    rot = np.array(sim.data.body_xmat[e.drawer_body_id]).reshape(3, 3)
    sim.data.set_joint_qpos(joint, np.concatenate([pos + rot @ np.asarray(local), np.asarray(quat_wxyz)]))
    sim.data.qvel[:] = 0.0
    sim.forward()
    env.reset_to(env.get_state())
    hold = env.current_action()
    for _ in range(settle_steps):
        env.step(hold)
