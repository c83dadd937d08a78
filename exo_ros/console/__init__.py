"""The therapist's console without ROS: status words, fault texts, request validation, the
patients directory, the session actions' records and the web application (aiohttp).

`exo_ros.nodes.exo_console` is the rclpy node that feeds it from the graph; nothing here knows
ROS, so every word the page shows and every request it refuses is unit-tested in isolation.
"""
