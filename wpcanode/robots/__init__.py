"""The robots that ship with wpcanode: one package each here (host code), with its device code in
kernels/<name>/ and its data in scenes/<name>/. ``wpcanode.robot.get_robot`` imports one on first use."""

DEFAULT = "quadrotor"
BUILTIN = {
    "quadrotor": "wpcanode.robots.quadrotor:ROBOT",
    "sphero": "wpcanode.robots.sphero:ROBOT",
    "push": "wpcanode.robots.push:ROBOT",
}
