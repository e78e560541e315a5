# The record of one trial of an experiment, published by the planner after every trial.

uint8 STATUS_OK = 0                       # behavior measured and offered to the archive
uint8 STATUS_SKIPPED_BELOW_THRESHOLD = 1  # f1 + f2 + f3 below the threshold: no robot time used
uint8 STATUS_TRACKING_LOST = 2            # tracking quality below the descriptor's threshold
uint8 STATUS_DRIVER_FAULT = 3             # the motor driver failed (link drop, write error)
uint8 STATUS_ABORTED = 4                  # interrupted (planner crash/shutdown) before completion
uint8 STATUS_SIM_FAULT = 5                # the simulated lab reported an invalid physics trial

std_msgs/Header header        # stamp: when the record was made (ROS clock)
string experiment_id          # experiment the trial belongs to
uint32 trial_id               # 0-based index of the trial in the experiment (skipped ones included)
string protocol               # "paper", "map_elites", "random", "repeatability"
string phase                  # "shared_random", "mutation", "random_control", "repeat", ...
string arm                    # archive the trial feeds: "shared", "map_elites", "random"
uint8[] parameters            # p = (f1, f2, f3), motor speeds 0..255
float64 duration              # requested motor run time, seconds
uint8 status                  # STATUS_*
string status_detail          # human-readable reason for a non-OK status
Behavior behavior             # measured behavior (OK and tracking lost; zeros otherwise);
                              # behavior.start/end: first/last mocap frame used (zero: none)
float64 fitness               # normalised fitness, 0..3 (NaN unless status is OK)
int32 bin                     # flat bin index in the arm's archive, -1 if none
int32[] bin_index             # per-dimension bin index (dX, dY, dPsi)
bool out_of_bounds            # the behavior fell outside the grid bounds and was kept in an edge bin
bool new_elite                # the trial filled an empty bin or replaced a less fit elite
builtin_interfaces/Time motors_on    # actual motors-on stamp reported by the driver (ROS clock)
builtin_interfaces/Time motors_off   # actual motors-off stamp reported by the driver (ROS clock)
int64 parent_trial_id -1      # the trial this one derives from, -1 (the default) if none: a
                              # mutation's parent elite, a re-evaluation trial's elite (the one
                              # it re-runs), an adaptive re-run's first run (absent in older
                              # bags: none)
string robot                  # the fleet robot (namespace, e.g. "robot_1") that ran it;
                              # "" for a one-robot experiment (absent in older bags: "")
