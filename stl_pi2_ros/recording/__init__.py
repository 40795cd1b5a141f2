"""Episode recording to ROS 2 (Jazzy) MCAP files, and reading them back.

One *episode* is the recorded mean-policy rollout of one PI^2 iteration: the
states, the commands, the per-subtask robustness ``rho_psi_i(t)`` with the
prescribed-performance funnel ``gamma_i(t) <= rho_psi_i(t) <= rho_max_i``,
and optionally the iteration's sampled rollouts.  It is written as a single
``.mcap`` file that ``ros2 bag info`` / ``ros2 bag play`` (Jazzy), Foxglove,
the ``mcap`` Python reader and ``rosbags`` all read without a
``metadata.yaml``.  This package never imports ROS.

Modules
-------
``episode`` (the data model: ``Disc``, ``Scene``, ``Episode``; the recording policy and file
naming), ``messages`` (message types, QoS metadata, message builders), ``cdr`` (the CDR bytes
of the per-step and bulky messages, written from arrays), ``display`` (poses with
heading and decimated paths, shared with the simulator node), ``writer``, ``reader`` and
``inspection`` (``stl-pi2 inspect``). Signal handling is ``stl_pi2_ros.signals``.

Symbols
-------
==============  =======================  ==========================================
symbol          code                     meaning
==============  =======================  ==========================================
``R``           ``len(robot_names)``     number of robots
``n = 2 R``     ``x.shape[-1]``          state dimension; robot ``i`` is ``x[..., 2i:2i+2]``
``T``           ``u.shape[0]``           number of steps; ``T + 1`` samples
``k``           ``k``                    sample index, time ``t_k = k dt``
``dt``          ``Episode.dt``           seconds per step
``M``           ``len(subtask_labels)``  number of subtasks ``phi_1..phi_M``
``N``           ``samples_x.shape[0]``   number of sampled rollouts
``rho_psi_i``   ``rho_psi[:, i]``        robustness of subtask ``i``'s non-temporal formula
``gamma_i``     ``gamma[:, i]``          lower funnel edge
``rho_max_i``   ``rho_max[i]``           upper funnel edge
==============  =======================  ==========================================

File layout
-----------
All messages use ``frame_id = 'world'``; ``header.stamp == log_time ==
publish_time`` is the *sim* time of the sample, ``t_k = round(k dt 1e9)`` ns
(computed per ``k``, never accumulated).  QoS profiles are stored per channel
in the ``offered_qos_profiles`` metadata (rosbag2 Jazzy, version-9 YAML) and
the RIHS01 type hash under ``topic_type_hash``.

=====================  ==================================  ========================  =======
topic                  type                                published at              QoS
=====================  ==================================  ========================  =======
/episode/info          std_msgs/msg/String (JSON)          t = 0, once               latched
/scene                 visualization_msgs/msg/MarkerArray  t = 0, once               latched
/scene/samples         visualization_msgs/msg/MarkerArray  t = 0, once (samples)     latched
/<robot>/pose          geometry_msgs/msg/PoseStamped       k = 0..T                  stream
/<robot>/cmd_vel       geometry_msgs/msg/TwistStamped      k = 0..T-1                stream
/<robot>/path          nav_msgs/msg/Path                   k % path_stride == 0, T   stream
/stl/robustness        std_msgs/msg/Float64MultiArray      k = 0..T                  stream
/stl/<subtask>/funnel  geometry_msgs/msg/Vector3Stamped    k = 0..T  (i = 1..M)      stream
/samples/<robot>       nav_msgs/msg/Path                   t = 0, N messages         stream
=====================  ==================================  ========================  =======

QoS *stream*: RELIABLE, VOLATILE, KEEP_LAST depth 10; *latched*: RELIABLE,
TRANSIENT_LOCAL, KEEP_LAST depth 1; both with liveliness AUTOMATIC and
infinite deadline, lifespan and liveliness lease duration.

* ``/<robot>/pose`` and ``/<robot>/path`` follow ``display`` (shared with the simulator
  node's live topics):
* ``/<robot>/pose``: position ``(x, y, 0)``; orientation is the yaw of the
  robot's command ``u_k`` (heading along the commanded velocity), held from
  the previous step when ``|u_k| < 1e-12`` or at ``k = T`` (no command);
  identity before any non-zero command.
* ``/<robot>/path``: the path so far (the ``/<robot>/pose`` messages
  ``0..k``).  To keep the file bounded, a path longer than
  ``path_max_poses`` poses is decimated with the smallest integer stride
  that fits, always keeping pose ``k`` (so a path has at most
  ``path_max_poses + 1`` poses).
* ``/stl/robustness``: ``data = rho_psi(t_k)`` (``M`` values), layout with one
  dimension labelled ``'subtask'``.
* ``/stl/<subtask>/funnel`` (``i = 1..M``, ``<subtask>`` the ``Scene.subtask_names``
  entry, ``phi<i>`` by default): ``vector.x = rho_psi_i``, ``vector.y = gamma_i``,
  ``vector.z = rho_max_i``.
* ``/samples/<robot>``: one Path per sampled rollout ``j`` (MCAP
  ``sequence = j``), header stamp ``0``; its poses carry the stamps of the
  sample times :func:`sample_indices` ``(T, sample_stride)`` (every
  ``sample_stride``-th sample plus the last one), identity orientation.
* ``/scene``: CYLINDER markers (height 0.02 m) for the discs -- goal green,
  obstacle red, region blue --, TEXT_VIEW_FACING labels of the discs and of
  the robots at their start positions, and a LINE_LIST of the formation
  links between the robots' *start* positions (omitted if no step was
  recorded).
* ``/episode/info``: JSON ``{"format", "dt", "metadata", "scene"}``; the same
  content is also written as the MCAP metadata record ``'episode'`` (string
  values: ``format``, ``dt``, and ``metadata`` / ``scene`` as JSON).
* The MCAP metadata record ``'rosbag2'`` holds ``serialized_metadata`` (a version-9
  ``BagMetadata`` in YAML with ``ros_distro: jazzy``, as rosbag2 Jazzy's MCAP storage writes
  it) and ``ROS_DISTRO: jazzy`` (``ros2 bag info`` shows it as the ROS distro).
* ``/scene`` is written when the first step arrives (it needs the start
  positions), or at close if no step was written; log time 0 either way.

Robustness to interruption: :class:`EpisodeWriter` finishes the file (last
chunk, summary, index) in ``__exit__``/``close`` for any exception including
``KeyboardInterrupt`` and ``SystemExit``; SIGINT/SIGTERM are deferred while a
step is written, so an interrupted file holds only whole steps.  Call
:func:`install_sigterm_handler` once in the main thread of a CLI so SIGTERM
raises ``SystemExit`` and both signals can be held back whichever thread the
kernel hands them to (a node calls ``install_deferrable_sigint`` before
``rclpy.init``; see ``stl_pi2_ros.signals``).  SIGKILL cannot be handled (the
unfinished last chunk is lost).
"""

from ..signals import install_sigterm_handler
from .episode import (
    FORMAT,
    Disc,
    Episode,
    Scene,
    episode_path,
    sample_indices,
    should_record,
    stamp_ns,
)
from .inspection import format_inspection, inspect, inspect_main
from .messages import TOPIC_TYPES, qos_profiles_yaml
from .reader import read_episode
from .writer import EpisodeWriter, write_episode

__all__ = [
    "Disc",
    "Scene",
    "Episode",
    "EpisodeWriter",
    "write_episode",
    "read_episode",
    "inspect",
    "format_inspection",
    "inspect_main",
    "should_record",
    "episode_path",
    "sample_indices",
    "stamp_ns",
    "install_sigterm_handler",
    "qos_profiles_yaml",
    "TOPIC_TYPES",
    "FORMAT",
]
