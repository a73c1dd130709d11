# recorder: every flm topic, /clock, /diagnostics, /rosout and the parameters into an MCAP bag.
#
# Every key is a parameter the recorder declares (`ros2 param describe /recorder NAME`); all are
# read-only: they shape the file being written. Not set here:
#   bag      the file to write (`bag:=PATH` in the launch file, `flm run --bag PATH`); by default
#            bags/flm_<timestamp>.mcap; an existing file is never overwritten
#   topics   record only these topics instead of every flm/ topic (a string list)
recorder:
  ros__parameters:
    # log_time = wall-clock receive time, as `ros2 bag record` writes by default; analysis uses
    # the messages' header stamps (sim time). The recorder's timers (chunk flush, topic
    # discovery, diagnostics) follow its clock, and a sim clock stands still while the plant
    # waits or has stopped, so it stays on the wall clock.
    use_sim_time: false
    compression: zstd           # zstd, lz4 or none
    chunk_interval: 1.0         # s (wall): a message waits at most this long in memory (SIGKILL bound)
    chunk_size: 4194304         # bytes (uncompressed) per chunk at most
    max_duration: 0.0           # s of log time per file; 0 = one file
    max_size: 0                 # bytes per file; 0 = one file
    discovery_period: 0.1       # s: how often the graph is searched for new topics (the rig is resumed once /clock is recorded too)
    qos_depth: 10000            # messages the middleware holds while the recorder is busy
    scene_rate: 20.0            # rig drawings (flm/rig_markers) per sim s for the bag's 3D view; 0 = none
