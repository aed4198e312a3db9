# Parameters of an 8-camera ring (the `ring8` simulator preset: 1280x1024 cameras on a
# ring of 3.2 m radius, 2.3 m high, looking at a ~1.6 m volume), for every node:
#   mocap-calib live --params config/ring8.yaml
#   ros2 launch mocap_calib calibration.launch.py params_file:=config/ring8.yaml
# See config/paper4.yaml for what each key means. Cameras that centroid on board publish
# /mocap/<cam>/markers themselves; otherwise run one detector per camera computer
# (ros2 run mocap_calib detector_node --ros-args -p cameras:=[cam3]) on one ROS_DOMAIN_ID.
/**:
  ros__parameters:
    cameras: [cam0, cam1, cam2, cam3, cam4, cam5, cam6, cam7]

calibrator:
  ros__parameters:
    image_width: 1280
    image_height: 1024
    frame_file: ''
    output_dir: calibration
    world_frame: mocap_world
    method: airls
    wand_length_mm: 0.0
    static_frames: 30
    # More cameras, each seeing the wand less often: more frames for the same samples.
    wand_frames_target: 1500
    status_rate_hz: 2.0
    gates:
      min_coverage: 0.5           # of the image region the collected volume reaches
      min_image_coverage: 0.10    # a ring camera sees the volume in a smaller part of its
                                  #   image: a warning only
      min_samples_per_camera: 100
      max_wand_sd_ratio: 1.5
      max_outlier_share: 0.02
      max_reprojection_rms_px: 1.0
      max_frame_scale_error: 2.0e-4  # 8 cameras refine the frame less tightly (<= 1e-4 seen)

matcher:
  ros__parameters:
    expected_markers: 2
    wand_length_mm: 0.0
    epipolar_gate_px: 20.0
    reprojection_gate_px: 20.0
    min_views_birth: 3            # of 8 cameras
    sync:
      key: stamp
      tolerance_ns: 2000000
      timeout_ns: 50000000

detector:
  ros__parameters:
    mode: fast
    min_area_px: 7.0
    max_area_px: 800.0
    reflection_mask_frames: 0

visualizer:
  ros__parameters:
    frustum_depth_mm: 800.0
    marker_rate_hz: 10.0
    diagnostics_rate_hz: 1.0
    stale_after_s: 2.0
    max_residual_px: 2.0
    window_frames: 120
    wand_length_mm: 0.0
    wand_length_tol_mm: 5.0
    volume_cell_mm: 100.0
