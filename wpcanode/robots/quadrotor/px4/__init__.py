"""The quadrotor on MAVLink 2: frames (ENU/FLU <-> NED/FRD), the link (pymavlink with a send lock,
.tlog, signing, faults), the PX4 offboard bridge (``wpcanode fly``) and a PX4-like simulated vehicle
(``wpcanode vehicle``)."""
