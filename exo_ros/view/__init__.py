"""What a viewer needs, without ROS: the leg's transforms from joint angles and its URDF
(`kinematics`), the session's channels with their ``ros2msg`` schemas and CDR encoding of the
derived messages (`channels`), and the derived topics a bag or a live view carries
(`leg_topics`: /robot_description, /tf_static, /tf). The thin nodes are exo_ros.nodes.exo_view
and the recorder (exo_ros.recording.recorder).
"""
