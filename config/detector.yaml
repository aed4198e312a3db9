# Parameters of the detector node (mocap_calib/ros/detector_node.py):
#   ros2 run mocap_calib detector_node --ros-args --params-file config/detector.yaml
# Every key below `cameras`, `image_topics` and `reflection_mask_frames` is a field of
# mocap_calib.core.detect.DetectorConfig (descriptions: `ros2 param describe /detector
# <name>`); the values are its defaults. Pixel convention: OpenCV (centre of the top-left
# pixel at (0, 0)).
/**:
  ros__parameters:
    # Node (read-only): the cameras served; images on /mocap/<cam>/image_raw unless
    # image_topics (same order) is given; observations on /mocap/<cam>/markers.
    cameras: [cam0, cam1, cam2, cam3]
    # image_topics: [/cam0/image_raw, /cam1/image_raw, /cam2/image_raw, /cam3/image_raw]
    # Frames of the empty volume per camera that learn the reflection mask (0 = no mask).
    reflection_mask_frames: 0

    # Pipeline: 'fast' (strided candidates, a compiled ROI measurement), 'tracked' (each
    # camera's blobs measured where the last frames predict them, a full fast scan when
    # one is lost or a new one appears) or 'paper' (the paper's full-frame pipeline).
    mode: fast
    refine: weighted              # weighted | cornersubpix | none
    # Blob filters (area at half maximum, px^2; circularity and aspect dimensionless).
    min_area_px: 7.0
    max_area_px: 800.0
    min_circularity: 0.8
    max_aspect: 1.4
    merged: reject                # reject | flag
    border_margin_px: 1
    # Paper pipeline: Gaussian blur, Otsu (floored), closing.
    blur_sigma_px: 1.0
    blur_kernel_px: 5
    close_kernel_px: 3
    paper_threshold_floor: true
    # Fast pipeline: sampling stride and threshold.
    stride: 4
    threshold_mode: adaptive      # adaptive | fixed
    threshold_dn: 60.0
    threshold_k_sigma: 8.0
    min_contrast_dn: 25.0
    # Measurement.
    roi_half_size_px: 24
    weight_k_sigma: 3.0
    subpix_win_px: 5
    subpix_max_iter: 30
    subpix_eps_px: 0.01
    # Saturation: a negative level means the dtype's maximum (255 / 65535); 4095 for a
    # 12-bit sensor in mono16.
    saturation_level_dn: -1.0
    saturation: weighted          # weighted | plateau | reject
    min_plateau_px: 3
    # Frame-level limits.
    max_foreground_fraction: 0.05
    max_candidates: 500
    # Reflection mask learning (with reflection_mask_frames > 0).
    mask_min_fraction: 0.8
    mask_dilation_px: 3
    # Tracked mode: a blob farther than this from its prediction (px) means a full scan;
    # a full scan at least every N frames (refreshes the threshold).
    track_max_shift_px: 1.5
    track_rescan_frames: 240
