# motor_driver parameters. Every strut setting is optional: the shared (top-level) value is the
# default of every strut, and struts.<name>.<setting> overrides it for one strut.
motor_driver:
  ros__parameters:
    strut_names: [strut_1, strut_2, strut_3]    # configured order = order of speeds everywhere

    # --- shared strut defaults (override per strut below) ---
    service_uuid: 7e5a0001-3c1b-4f6e-9a51-0d1a2b3c4d5e
    command_uuid: 7e5a0002-3c1b-4f6e-9a51-0d1a2b3c4d5e     # writable speed characteristic
    telemetry_uuid: 7e5a0003-3c1b-4f6e-9a51-0d1a2b3c4d5e   # notify characteristic ("" = none)
    encoding: ascii            # ascii: decimal text "150" | byte: one byte 0..255
    terminator: ""             # appended to every command, escapes allowed (e.g. "\n")
    write_with_response: true  # true: GATT write request (acknowledged); false: write command
    min_effective_speed: 0     # nonzero speeds below this are raised to it (0 = off; e.g. 15)
    kick_speed: 255            # spin-up kick speed when a motor starts from rest
    kick_duration: 0.0         # spin-up kick length in s (0 = no kick; e.g. 0.2 for stiff motors)
    telemetry_speed_field: 0   # CSV field of the telemetry holding the motor speed (-1 = none)

    # --- per strut: ble_name (default TQD-Strut-<n>) or address (wins when set). By name, two
    #     devices with one strut's name refuse the connect; the chosen address is logged. ---
    struts:
      strut_1: {ble_name: TQD-Strut-1, address: ""}
      strut_2: {ble_name: TQD-Strut-2, address: ""}
      strut_3: {ble_name: TQD-Strut-3, address: ""}

    # --- links ---
    scan_timeout: 5.0                # s per scan for the missing struts
    connect_timeout: 5.0             # s per connect attempt (incl. service discovery)
    write_timeout: 1.0               # s per GATT write
    reconnect_backoff_initial: 0.5   # s, doubled after every failed round
    reconnect_backoff_max: 5.0       # s
    name_scan_window: 1.0            # s a by-name scan listens for look-alike devices

    # --- strut safety contract (README): firmware watchdog + keep-alives ---
    firmware_watchdog: true          # the firmware stops a motor without commands (false: UNSAFE)
    watchdog_timeout: 0.5            # s: the firmware's watchdog timeout
    keepalive_period: 0.1            # s between keep-alives while a motor runs (<= timeout/2)
    link_process: true               # BLE links + keep-alives in a process of their own (no GIL
                                     # shared with this node's executor; false: a thread here)
    link_lease_timeout: 3.0          # s: that process stops every strut when this node has not
                                     # answered it for this long (hung or frozen; a node starved
                                     # of CPU was seen silent 1.0 s under load)
    link_priority: 10                # SCHED_RR priority of the BLE loop (0 = normal scheduling;
                                     # needs CAP_SYS_NICE or an rtprio limit, else a warning)

    # --- interfaces ---
    max_drive_duration: 120.0        # s; longer drive goals are rejected
    state_rate: 10.0                 # Hz the driver checks its state: /motors/state goes out on
                                     # every change (at once, or at the next check)
    state_heartbeat: 1.0             # s: an unchanged /motors/state at most this often (0: every
                                     # check, as before); <= 2 s (the planner waits 5 s)
    diagnostics_period: 1.0          # s between /diagnostics messages
