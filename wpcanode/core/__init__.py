"""What every part of the engine shares: typed configuration, atomic files, scale-out, progress,
seeds and Warp start-up. Nothing here knows a robot."""
