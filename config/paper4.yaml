# Parameters of the paper's 4-camera rig (Yuhai et al., Photonics 2024, section 2.1:
# four 1280x1024 cameras ~1 m apart on one stand, the volume ~2.5 m away), for every
# node of the calibration:
#   mocap-calib live --params config/paper4.yaml [--replay bags/paper4_session]
#   ros2 launch mocap_calib calibration.launch.py params_file:=config/paper4.yaml
#   ros2 run mocap_calib calibrator_node --ros-args --params-file config/paper4.yaml
# `/**` applies to every node; a section named after a node (calibrator, matcher,
# detector, visualizer) applies to that node only. A node ignores the keys it does not
# declare. Units: mm, px, s, Hz. The full lists with their defaults: config/detector.yaml,
# config/matcher.yaml, and `ros2 param describe /<node> <name>`.
/**:
  ros__parameters:
    # Camera names in rig order (read-only). Each camera's blobs arrive on
    # /mocap/<cam>/markers, its images (detector) on /mocap/<cam>/image_raw.
    cameras: [cam0, cam1, cam2, cam3]

calibrator:
  ros__parameters:
    image_width: 1280             # px, every camera
    image_height: 1024
    frame_file: ''                # '' = the paper's three-axis frame (config/three_axis_frame.yaml)
    output_dir: calibration       # calibration.yaml, camera_info files, candidate/ (read-only)
    world_frame: mocap_world      # frame_id of /tf_static, /mocap/rig, the markers
    camera_info_topic: /mocap/calibration/{camera}/camera_info  # the calibrated CameraInfo
                                  #   (read-only; /mocap/<cam>/camera_info is the driver's)
    method: airls                 # dlt | airls | lm | sba | airls-projection
    wand_length_mm: 0.0           # 0 = the frame's Z axis (250.03 mm)
    static_frames: 30             # frames of the still frame per camera
    wand_frames_target: 1000      # good wand frames to collect (the paper: ~1000)
    wand_frame_stride: 1          # keep one frame in k: 8 spreads the 1000 over ~67 s of
                                  #   wanding, more of the volume (see README, Accuracy)
    status_rate_hz: 2.0           # /mocap/calibration/status
    collect_timeout_s: 0.0        # end the wand collection after this long, optimise what it
                                  #   has if the gates allow, else fail naming what is short
                                  #   (0 = until the target or the recorded take's end)
    stall_s: 5.0                  # the status says "no matched wand frame for N s: ..." after
    gates:                        # a result failing one is kept as a candidate, not published
      min_coverage: 0.5           # share of the image cells the collected volume reaches
                                  #   that the wand visited, per camera
      min_image_coverage: 0.15    # share of all image cells: a warning only
      min_samples_per_camera: 100
      max_wand_sd_ratio: 1.5      # SD of the wand-length error / the SD the noise predicts
      max_outlier_share: 0.02     # wand frames left out as outliers
      max_reprojection_rms_px: 1.0
      max_frame_scale_error: 1.0e-4  # static frame's size in the refined rig vs true:
                                     #   a wrong wand_length_mm shows here
    refine:                       # the optimiser (method airls)
      polish: true                # end with the maximum-likelihood step (false = the paper's
                                  #   AIRLS result as it converged)
      outlier_factor: 6.0         # that step leaves out errors > this x their term's median
      ridge: 1.0                  # Tikhonov weight toward the initial (static) rig
      distortion_prior_sd:        # that step's Gaussian prior per coefficient, sd
        k2: 0.1                   #   (negative = none; k1, p1, p2, k3 too)
      frame_tolerance_mm: 0.0     # the static frame's build tolerance, SD per coordinate (mm):
                                  #   that step weighs eq. 10-13 by noise + this (0 = exact)
    rematch:                      # match, refine, re-match (README, Quality gates; read-only)
      max_passes: 3               # refinements at most (1 = match once, as the paper does)
      first_gate_px: 0.0          # the first matching's pixel gates (0 = the matcher's, 20 px)
      first_length_gate: 0.2      # the first matching's wand-length gate, share of the wand
      factor: 6.0                 # later gates: this x the refined rig's residuals

matcher:
  ros__parameters:
    expected_markers: 2           # the wand
    wand_length_mm: 250.03        # the calibration wand: a frame whose triangulated length is
    wand_length_tol_mm: 80.0      #   off by more than this is no wand frame (e.g. another wand
                                  #   in view); generous, the first rig is the static DLT one
    epipolar_gate_px: 20.0        # generous: the first rig is the static DLT one
    reprojection_gate_px: 20.0
    sync:
      key: stamp                  # the cameras are hardware-synchronised
      tolerance_ns: 2000000       # below half the frame period (4 ms at 120 Hz)
      timeout_ns: 50000000

detector:
  ros__parameters:
    # Only started for image streams (mocap-calib live --detector, or a bag of images).
    mode: fast                    # fast | paper (section 2.2: blur, Otsu, closing)
    min_area_px: 7.0
    max_area_px: 800.0
    reflection_mask_frames: 0     # > 0: learn a mask of static reflections first

visualizer:
  ros__parameters:
    frustum_depth_mm: 400.0       # drawn frustum length
    marker_rate_hz: 10.0          # /mocap/markers_viz
    diagnostics_rate_hz: 1.0      # /diagnostics
    stale_after_s: 2.0            # no observations this long: ERROR
    max_residual_px: 2.0          # reprojection RMS of matched blobs: WARN above, ERROR > 3x
    window_frames: 120
    wand_length_mm: 0.0           # 0 = the frame's; the live wand is green within the tolerance
    wand_length_tol_mm: 5.0
    volume_cell_mm: 100.0         # covered volume: cubes of this edge the wand has visited
