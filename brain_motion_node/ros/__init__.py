"""The thin ROS shell: the only modules that import rclpy.

``node`` (brain_motion_node: adapts messages and parameters to the core pipeline),
``node_params`` / ``param_docs`` (its parameters and the generated params file),
``rostools`` (the bag player and recorder behind ``brain-motion play/record/live``).
"""
