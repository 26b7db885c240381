# One input pose frame's outcome in `detgn serve`, with its forecast when status is "ok"
# (detgn docs/REALTIME.md, "detgn serve"). Arrays are flattened row-major: T horizons, J joints,
# K samples. Positions in mm in the frame of the input poses, covariances in mm^2.

std_msgs/Header header  # stamp: the input frame's timestamp t (s); frame_id: detgn serve --frame-id
uint64 seq  # the input frame's seq, else the number of frames received before it
string status  # a detgn.Status value (ok, filling, gap_reset, ...), or bad_input: the frame was unreadable
string message  # why, in one line
float32 latency_ms  # from the frame's receipt by detgn serve to this message's publication
uint64 late  # frames so far published more than the deadline after their receipt
uint64 dropped  # frames so far dropped unforecast, because newer ones were waiting
float32 p  # level of the ellipsoids whose covariances are covariance_mm2
bool recalibrated  # whether the model's stored conformal factors scale covariance_mm2
string[] joint_names  # J names: the order of the joint axis
string[] held_joints  # joints held from an earlier frame somewhere in the window
float32[] horizons_s  # (T,) seconds after the stamp
float32[] mean_mm  # (T, J, 3) the point forecast
float32[] center_mm  # (T, J, 3) the ellipsoids' centres (the predictive distribution's mean)
float32[] covariance_mm2  # (T, J, 3, 3) the ellipsoids' covariances; empty for a model without uncertainty
uint32 samples  # K
float32[] samples_mm  # (K, T, J, 3) trajectory samples; empty unless detgn serve --publish-samples
