# What one node has taken from its inputs and sent on its outputs (/mocap/progress,
# reliable, transient local: one writer per node, several times a second while messages
# flow, once a second otherwise). A replay paces itself by it: it keeps no more than a
# window of messages unacknowledged on any topic on the way, so no queue overflows
# whatever the load. The calibrator's status shows the per-camera counters.

# stamp: node time of this message. frame_id: unused.
std_msgs/Header header

# Name of the node (e.g. 'matcher', 'calibrator').
string node

# Input topics, and the messages taken from each since the node started (counts).
string[] input_topics
uint64[] input_received

# Output topics, and the messages published on each since the node started (counts).
string[] output_topics
uint64[] output_sent

# The rig in use: header stamp of the /mocap/rig message the node matches with (matcher)
# or published last (calibrator), ns; 0 = none yet.
int64 rig_stamp_ns

# Per camera, parallel to camera_names (the matcher's synchroniser; empty otherwise):
string[] camera_names
# frames of the camera taken (counts),
uint64[] frames_received
# frames refused: malformed, before a rig, a camera not in the rig, a repeat (counts),
uint64[] frames_dropped
# frames that came after their rig frame had gone out without them (counts),
uint64[] frames_late
# rig frames that went out without this camera (counts),
uint64[] frames_missing
# node time of the camera's last frame, ns (0 = none yet).
int64[] last_received_ns
