"""The ``recorder`` node: every flm topic, the configuration and the clock into an MCAP bag.

What it records
    Every topic under the node's ``flm/`` namespace found on the graph (checked every
    ``discovery_period``; the ``topics`` parameter narrows this set), plus the configuration and
    health topics analysis needs: ``flm/node_parameters`` (transient local, so the latched
    configuration of nodes started earlier arrives too), ``/parameter_events``, ``/rosout``,
    ``/diagnostics`` and ``/clock``. The data topics of the interface contract are subscribed at
    start-up, before their publishers exist, so a plant started after the recorder loses nothing.
    Other topics are subscribed when discovered, with rosbag2's QoS adaptation (reliable and
    transient local only if every publisher offers it).

How it writes
    Raw (serialized) subscriptions, written as received: ``log_time`` = the middleware's receive
    time (the node's ROS clock under ``use_sim_time``), ``publish_time`` = the publisher's source
    timestamp, the DDS publication sequence number as the MCAP sequence. Each callback drains its
    subscription's queue, so the executor's per-callback cost is paid once per burst.

Each sample once
    A lockstep plant re-sends the sample it waits on (``resend_period``; also once when ``flm run``
    resumes it, so every bag of a run had sample 0 twice on ``flm/joint_states`` and
    ``flm/measured_joint_states``), with its ``/clock``, and a controller or observer answers each
    copy alike. On a per-sample topic (``sensor_msgs/JointState``) and on ``/clock`` a message
    with the stamp and the bytes of the message just written on it is such a copy: it is counted
    (``resent``) and not written, so a foreign tool reads each sample once. A message with a
    new stamp is always written, and so is one that repeats the stamp with other content (not a
    copy: a second writer on the topic, say; counted in ``duplicate_stamps`` on
    ``flm/joint_states``). Bags written before this hold the copies; ``flm analyze`` still takes
    one row per stamp.

What a kill can lose
    The open chunk is closed (compressed and handed to the operating system) once its oldest
    message is ``0.75 * chunk_interval`` old, checked on every write and by a timer every
    ``chunk_interval / 4``: at any moment at most ``chunk_interval`` seconds (default 1 s) of
    received messages, one chunk, are held only in memory. SIGKILL loses those, plus what the
    middleware had received but the node had not yet taken; the file stays readable (see
    :class:`flm_tools.bag.BagReader`). SIGINT and SIGTERM finish the file (summary, footer).

Status
    A latched ``diagnostic_msgs/DiagnosticStatus`` on ``flm/recorder/status``
    (:mod:`flm_tools.recorder_status`): the bag's files, the nodes whose parameter snapshot it
    holds, per topic the publishers matched now and the messages written (and, per per-sample
    topic, the distinct samples and the stamp of the last). Published at
    once when a publisher is matched or lost or a snapshot arrives, every 0.1 s while the counts
    change, and when the bag is closed; ``flm run`` waits on it (never on the file) before it
    resumes the plant and before it stops the rig. It is not recorded.

The rig's 3D view
    Besides ``flm/joint_states`` it writes ``flm/rig_markers`` (``visualization_msgs/MarkerArray``,
    :mod:`flm_tools.scene_markers`): the rig drawn from the URDF at the samples that open each
    ``1 / scene_rate`` of sim time, with their stamps and log times, so that Foxglove's 3D panel
    (the shipped layout) and RViz show a bag as ``live_view`` shows the live rig. Not a topic of
    the graph: derived from the recorded joint states; ``scene_rate`` 0 leaves it out. For a
    beam link the plant's ``flm/live/link_shape`` (its modal coordinates at the live rate, the
    one live topic recorded: it has no per-sample original) bends the drawn link on the beam's
    deflected shape: while that topic has a writer, each drawing takes the newest modal
    coordinates stamped at or before it, waiting for those of its own stamp (another topic,
    drained in turn) until they, a later drawing or the bag's end come. A shape that is no beam's
    (more than 8 values, not finite) is recorded, not drawn, and said in a throttled warning.

Drops
    Lost-message events of the middleware and gaps in the header stamps of ``flm/joint_states``
    (a stamp step larger than 1.5 times the smallest step seen counts the missing samples) are
    counted, published at 1 Hz on ``/diagnostics`` (so the bag records them) and written in the
    ``flm_recorder_summary`` metadata record when the bag is closed.

The package, one concern a module (the public names are re-exported here):

* :mod:`flm_tools.recorder.parameters`: the parameter table, its checks, the default bag name;
* :mod:`flm_tools.recorder.topics`: every topic fact the recorder uses (the contract's topics,
  their types and QoS, the topics always recorded, the per-sample rule) and what it records;
* :mod:`flm_tools.recorder.accounting`: per-topic counters, re-sent copies, stamp gaps, the
  status and diagnostics built from them (no rclpy);
* :mod:`flm_tools.recorder.scene`: when the rig is drawn and with which beam shape;
* :mod:`flm_tools.recorder.writer`: the files of the bag and the write path;
* :mod:`flm_tools.recorder.node`: the :class:`Recorder` node and :func:`main`.

:mod:`flm_tools.recorder_status` (the status's keys) stays outside the package: the launcher reads
it in processes that never load rclpy, which importing this package does.
"""

from flm_tools.recorder.accounting import RecorderStats
from flm_tools.recorder.node import Recorder, main, publish_configuration
from flm_tools.recorder.parameters import PARAMETERS, RecorderConfigError, default_bag_path
from flm_tools.recorder.topics import STATUS_QOS
from flm_tools.recorder_status import split_path

__all__ = ['Recorder', 'RecorderStats', 'RecorderConfigError', 'PARAMETERS', 'default_bag_path',
           'split_path', 'STATUS_QOS', 'publish_configuration', 'main']
