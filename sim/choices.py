"""The values a user chooses from, each list defined here once: the run spec, the swarm file,
the CLI and the simulator all take theirs from this module (it imports nothing, so the CLI can
offer the choices without loading torch)."""

CLOCKS = ("lockstep", "realtime")  # one message round per tick (reproducible), or wall clock
RADIO_MODES = ("radio", "direct")  # a radio process enforces R, or agents keep peers within R
# How the launcher links a run's processes over loopback Zenoh: "hubs" (the sim server,
# coordinator and radio listen, each agent links to those three: one hop a message) or "router"
# (every process a client of one router: two hops). Direct mode needs the router.
NETWORKS = ("hubs", "router")
CONTROLLERS = ("centralized", "local", "gnn")  # the expert, the paper's local law, the policy
PRECISIONS = ("float64", "float32")  # arithmetic of the batched GNN
DIMS = (2, 3)
ZENOH_MODES = ("client", "peer")  # a standalone agent's Zenoh session
# The robots' dynamics, the names of sim.dynamics.MODELS (a test keeps the two in step).
MODELS = ("point_mass", "unicycle", "quadrotor")
# How an agent's command reaches its robot: an acceleration on cmd/<id> (a point mass, or a
# simulated quadrotor), a ROS 2 cmd_vel over Zenoh (a unicycle; agent.ros2), or MAVLink 2
# setpoints to its autopilot (a quadrotor; agent.mavlink).
BACKENDS = ("zenswarm", "ros2", "mavlink")
# Where the coordinator's poses come from: the sim server's truth, a Qualisys QTM RT server,
# libmotioncapture (Vicon, OptiTrack, VRPN, ...) or a recorded mocap log.
MOCAP_SOURCES = ("sim", "qtm", "motioncapture", "replay")
# The sources a simulated run (`zenswarm launch`) can serve its own robots through, and those
# that are a mocap system of their own (a lab's, `zenswarm mocap`).
SIMULATED_MOCAP = ("sim", "qtm")
LAB_MOCAP = tuple(s for s in MOCAP_SOURCES if s != "sim")
