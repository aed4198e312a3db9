# Progress of the calibrator (/mocap/calibration/status).
#
# Per-camera arrays are parallel to camera_names (rig order).

uint8 STATE_IDLE=0
uint8 STATE_CAPTURING_STATIC=1
uint8 STATE_STATIC_CALIBRATED=2
uint8 STATE_COLLECTING_WAND=3
uint8 STATE_OPTIMISING=4
uint8 STATE_VALIDATED=5
uint8 STATE_PUBLISHED=6
uint8 STATE_FAILED=7

# stamp: time of this status. frame_id: the world frame.
std_msgs/Header header

# Current state, one of STATE_* (dimensionless).
uint8 state
# Lower-case name of the state, e.g. 'collecting_wand'.
string state_name

# Calibration mode in progress: 'full', 'refine' or 'static-only'
# (StartCalibration.MODE_*); '' when idle.
string mode

# Camera names in rig order.
string[] camera_names

# Per camera: frame markers labelled in the static capture (count).
uint32[] static_marker_counts

# Per camera: wand observations collected (count).
uint32[] wand_sample_counts

# Per camera: fraction of the image area covered by wand samples, 0..1.
float32[] coverage_fraction

# Per camera: the image-coverage grid behind coverage_fraction. coverage_rows x
# coverage_cols cells per camera, row-major from the top-left cell, the cameras one after
# another in rig order: wand observations in each cell (count). The fraction is the share
# of cells with at least one.
uint16 coverage_cols
uint16 coverage_rows
uint32[] coverage_cells

# The quality gates a camera's wand samples must pass: wand observations (count) and
# coverage_fraction (0..1). A camera is done collecting when it has both.
uint32 min_samples_per_camera
float32 min_coverage

# Good wand frames collected so far, and the target (counts).
uint32 wand_frames
uint32 wand_frames_target

# Overall progress of the current state, 0..1 (dimensionless).
float32 progress

# Wand-length error of the latest wand frame under the current calibration, mm
# (measured minus nominal length). NaN when unknown.
float64 live_wand_length_error_mm

# Error statistics of the last completed step (units in each entry).
ErrorStatistic[] last_errors

# Human-readable detail (e.g. what the user should do next, or why it failed).
string message

# Per camera, parallel to camera_names, as the matcher last reported them on
# /mocap/progress (empty before it is heard): frames received, frames dropped (refused:
# malformed, before a rig, a repeat) and frames late (after their rig frame had gone out
# without them), counts.
uint64[] frames_received
uint64[] frames_dropped
uint64[] frames_late

# Why the wand collection is stalled, in words ('' = it is not), e.g.
# "no matched wand frame for 5 s: camera 'cam2' silent since 12:01:03 UTC (5 s)".
string stall
