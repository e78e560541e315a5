# State of the motor driver: commanded and confirmed speeds and per-strut BLE link state.
# A commanded speed is the driver's intent; only a confirmed speed is a fact about the strut.

uint8 LINK_DISCONNECTED = 0   # not connected (never found, or dropped)
uint8 LINK_CONNECTING = 1     # scanning / connecting / resolving services
uint8 LINK_CONNECTED = 2      # connected, command characteristic ready

uint8 CONFIRMED_NONE = 0      # unknown: link down, never confirmed, or an unacknowledged write
uint8 CONFIRMED_ACK = 1       # the strut acknowledged the write of that speed (GATT write request)
uint8 CONFIRMED_TELEMETRY = 2 # the strut's own telemetry reported that speed

std_msgs/Header header        # stamp: when this state was published (ROS clock)
string[] names                # strut names in the driver's configured order
uint8[] speeds                # COMMANDED: last speed the driver wrote (or is writing) per strut, 0..255
uint8[] link_states           # LINK_* per strut
string[] addresses            # BLE address per strut ("" while unknown)
bool driving                  # true while a DriveMotors goal holds the motors
bool all_connected            # true when every strut is LINK_CONNECTED (a drive may start)
int16[] confirmed_speeds      # CONFIRMED: last speed the strut confirmed, 0..255; -1 = unknown
uint8[] confirmed_by          # CONFIRMED_* per strut: where confirmed_speeds comes from
bool firmware_watchdog        # the struts' firmware stops a motor without keep-alives (parameter)
