behavior_descriptor:
  ros__parameters:
    bodies: [strut_1, strut_2, strut_3]
    yaw_reference: strut_1        # a body name (the paper's choice) or "fitted"
    min_tracking_quality: 0.9     # fraction of frames with every body tracked
    buffer_seconds: 120.0
    expected_rate_hz: 300.0       # camera rate: sizes the buffer (the frame check uses the rate
                                  # of the stream received: QTM timestamps / frame-number step)
    min_frame_fraction: 0.9       # fail a window holding fewer than this fraction of its frames
    reliable: false               # subscribe reliable (the bridge must offer qos: reliable)
    drain_limit: 500              # frames taken per executor wake-up (poll_period 0)
    poll_period: 0.05             # s (steady): the queued frames taken at once (0: a callback per
                                  # wake-up, ~2x the CPU at 300 Hz); queue_depth must hold a period
    wait_poll_period: 0.002       # s (steady): taken this often while a compute waits for them
    wait_timeout: 5.0             # wall seconds to wait for the stream to pass the window end
    queue_depth: 2000
    rigid_bodies_topic: mocap/rigid_bodies
