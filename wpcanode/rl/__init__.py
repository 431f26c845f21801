"""The model-free baselines (paper Table "baselines"; issue 14) on rsl-rl's PPO: the VecEnv adapter
over any robot's Warp worlds (vec_env; a robot's methods, e.g. the quadrotor's DATT, come from
Robot.control.policy_methods), the exported policies users
keep (policy: safetensors + JSON) and ``wpcanode train-policy`` (train). Training needs rsl-rl-lib
(the ``rl`` extra, loaded only there); flying an exported policy does not."""
