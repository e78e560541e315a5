# replay: play trial bags back onto their original topics with their original timing.
replay:
  ros__parameters:
    bags: [""]              # bag folders, experiment folders or bags/ folders (also positional CLI args)
    rate: 1.0               # playback rate factor
    loop: false
    start_offset: 0.0       # seconds skipped at the start of each bag
    topics: [""]            # only these topics ("" = all)
    exclude_topics: [""]
    trials: ""              # e.g. "3,5-7"
    clock: true             # publish /clock from the bags' log times
    clock_hz: 100.0
    max_gap: 1.0            # cap on the gap between consecutive bags, seconds
    delay: 0.5              # wait before the first message, seconds
    max_lag: 0.01           # behind schedule by more than this (s): go on from there, no burst
    wait_for_subscribers: 0
    wait_topic: /mocap/rigid_bodies
    wait_timeout: 10.0
