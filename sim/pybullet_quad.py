"""The Crazyflie bodies of sim.cf2x stepped in PyBullet (`pip install zenswarm[pybullet]`): the
cross-check of the numpy model, and what a user picks who wants PyBullet's rigid-body solver
(robot.physics = "pybullet").

One DIRECT-mode world holds every drone of a batch, loaded from the URDF the project ships
(sim/data/cf2x.urdf) with its inertia; drones do not collide with each other (trials share the
world, and the numpy model has no collisions), only with the ground plane. Each physics step:
the rotors' speeds lag toward their command exactly as in sim.cf2x.fly's physics step, each rotor's
thrust kf·ω² goes on its rotor link and the yaw torque km·(−ω0² + ω1² − ω2² + ω3²) on the
centre-of-mass link, both in the link frame (re-applied every step: PyBullet clears external
forces after each stepSimulation; a child link, since some PyBullet versions mix up the
frames of torques on the base), then the state is read back into the Body.
"""

from __future__ import annotations

import math
from importlib import resources

import numpy as np
from scipy.spatial.transform import Rotation

from agent.errors import ConfigError
from sim import cf2x

ROTOR_LINKS = (0, 1, 2, 3)
COM_LINK = 4


def _pybullet():
    try:
        import pybullet
    except ImportError:
        raise ConfigError(
            "robot.physics: 'pybullet' needs PyBullet (pip install 'zenswarm[pybullet]')"
        ) from None
    return pybullet


def urdf_path() -> str:
    return str(resources.files("sim") / "data" / "cf2x.urdf")


def check(quad: cf2x.Quad) -> None:
    """PyBullet is there, and the quadrotor is the URDF's."""
    _pybullet()
    if quad != cf2x.Quad():
        raise ConfigError(
            "robot.physics: 'pybullet' flies the shipped CF2X URDF; its constants cannot be"
            " changed (use the numpy model for another quadrotor)"
        )


class PybulletBodies:
    """The PyBullet world of the drones of `body` (leading axes flattened), stepping at dt_s."""

    def __init__(self, body: cf2x.Body, quad: cf2x.Quad, dt_s: float):
        p = self.p = _pybullet()
        check(quad)
        self.shape = body.pos.shape[:-1]
        self.client = p.connect(p.DIRECT)
        p.setGravity(0, 0, -cf2x.GRAVITY_MPS2, physicsClientId=self.client)
        p.setTimeStep(dt_s, physicsClientId=self.client)
        p.setRealTimeSimulation(0, physicsClientId=self.client)
        plane = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=self.client)
        p.createMultiBody(0, plane, physicsClientId=self.client)
        pos = body.pos.reshape(-1, 3)
        rot = body.rot.reshape(-1, 3, 3)
        self.ids = []
        for i in range(len(pos)):
            drone = p.loadURDF(
                urdf_path(),
                pos[i].tolist(),
                Rotation.from_matrix(rot[i]).as_quat().tolist(),  # (x, y, z, w), as PyBullet
                flags=p.URDF_USE_INERTIA_FROM_FILE,
                physicsClientId=self.client,
            )
            for link in range(-1, COM_LINK + 1):  # collide with the ground (group 1) alone
                p.setCollisionFilterGroupMask(drone, link, 2, 1, physicsClientId=self.client)
            self.ids.append(drone)
        self.dt_s = dt_s

    def step(self, body: cf2x.Body, rpm_cmd: np.ndarray, quad: cf2x.Quad) -> cf2x.Body:
        """One physics step (body updated in place, as each of sim.cf2x.fly's physics steps is)."""
        p, c = self.p, self.client
        target = np.clip(rpm_cmd, 0.0, quad.max_rpm)
        body.rpm += (target - body.rpm) * (1.0 - math.exp(-self.dt_s / quad.rotor_tau_s))
        sq = (body.rpm * body.rpm).reshape(-1, 4)
        for i, drone in enumerate(self.ids):
            for link in ROTOR_LINKS:
                force = [0.0, 0.0, float(quad.kf * sq[i, link])]
                p.applyExternalForce(drone, link, force, [0, 0, 0], p.LINK_FRAME, physicsClientId=c)
            yaw = quad.km * (-sq[i, 0] + sq[i, 1] - sq[i, 2] + sq[i, 3])
            p.applyExternalTorque(
                drone, COM_LINK, [0.0, 0.0, float(yaw)], p.LINK_FRAME, physicsClientId=c
            )
        p.stepSimulation(physicsClientId=c)
        pos, vel = body.pos.reshape(-1, 3), body.vel.reshape(-1, 3)  # views: written through
        rot, omega = body.rot.reshape(-1, 3, 3), body.omega.reshape(-1, 3)
        for i, drone in enumerate(self.ids):
            xyz, quat = p.getBasePositionAndOrientation(drone, physicsClientId=c)
            lin, ang = p.getBaseVelocity(drone, physicsClientId=c)
            r = np.array(p.getMatrixFromQuaternion(quat)).reshape(3, 3)
            pos[i], vel[i], rot[i] = xyz, lin, r
            omega[i] = r.T @ np.array(ang)  # world → body rates
        return body

    def close(self) -> None:
        if self.client is not None and self.p.isConnected(self.client):
            self.p.disconnect(self.client)
        self.client = None
