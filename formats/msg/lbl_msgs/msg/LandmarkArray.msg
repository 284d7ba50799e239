# LandmarkArray.msg
std_msgs/Header header          # stamp = when the logger received it; frame_id = sensor name in the config
lbl_msgs/Landmark[] landmarks
