"""Live view of the Tensegrity QD graph: Foxglove WebSocket server, visualisation topics, layout.

ROS-free core: :mod:`msgdefs` (complete ros2msg definitions), :mod:`channels` (topic filters and
rate caps), :mod:`markers` (struts, trail, start frame), :mod:`heatmap` (the archive picture),
:mod:`layout` (the shipped Foxglove layout). Thin rclpy nodes: :mod:`live_view_node`,
:mod:`viz_node`.
"""
