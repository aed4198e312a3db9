# Parameters of the matcher node (mocap_calib/ros/matcher_node.py):
#   ros2 run mocap_calib matcher_node --ros-args --params-file config/matcher.yaml
# The top-level keys below `cameras` are fields of mocap_calib.core.matching.MatcherConfig,
# `sync.*` those of mocap_calib.core.sync.SyncConfig (camera names come from the rig);
# the values are their defaults (descriptions: `ros2 param describe /matcher <name>`).
# Pixel gates are in ideal (undistorted) pixels; the defaults suit the static DLT rig.
/**:
  ros__parameters:
    # Node (read-only): cameras whose /mocap/<cam>/markers are matched.
    cameras: [cam0, cam1, cam2, cam3]

    # Stream synchronisation (read-only): group by header stamp within tolerance_ns;
    # an incomplete group is released timeout_ns after its first message.
    sync:
      key: stamp                  # stamp | frame_index
      tolerance_ns: 2000000       # keep below half the frame period (4 ms at 120 Hz)
      timeout_ns: 50000000
      max_pending: 16

    # The 3D gates relative to the wand (as offline): in wand lengths L, and L per second
    # where they bound the motion between frames (divided by rate_hz). They set the five
    # *_mm gates below that are at their defaults from wand_length_mm (the rig's unit),
    # or, with no wand length, from the rig's own scale: any unit matches alike.
    rate_hz: 120.0                # the cameras' frame rate, Hz
    length_gate: true             # false: wand_length_mm scales the gates, gates no length
    gates:
      length_tol: 0.3199616046074471      # wand_length_tol_mm = 80 mm for 250.03 mm
      duplicate_radius: 0.11998560172779267  # duplicate_radius_mm = 30 mm
      min_depth: 0.3999520057593089       # min_depth_mm = 100 mm
      track_speed: 47.994240691117064     # L/s: track_gate_mm = 100 mm at 120 Hz
      track_growth_speed: 4.799424069111707  # L/s: track_gate_growth_mm = 10 mm at 120 Hz

    # Matching (eq. 7-9) and tracking.
    expected_markers: 2
    wand_length_mm: 0.0           # <= 0: no length gate; 250.03 for the paper's wand
    wand_length_tol_mm: 80.0
    epipolar_gate_px: 20.0
    image_term: none              # none | raw | centered
    image_weight: 0.0
    reprojection_gate_px: 20.0
    merge_separation_px: 25.0
    duplicate_radius_mm: 30.0
    min_depth_mm: 100.0
    max_blobs_per_camera: 10
    extra_candidates: 2
    min_views_birth: 3
    track_gate_mm: 100.0
    track_gate_growth_mm: 10.0
    max_gap_frames: 10
    fallback_gate_px: 20.0
    track_alpha: 0.6
    track_beta: 0.2
