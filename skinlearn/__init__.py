"""skinlearn: learned proprioception and adaptive curvature control for a soft robot.

Layout (one folder per domain):

- ``sim/``      the digital twin of the rig (segment, pneumatics, skins, motion capture)
- ``rig/``      the Rig boundary that every loop drives, and its implementations
- ``record/``   actuation patterns and recording sessions (MCAP)
- ``data/``     datasets: sessions resampled to the tick grid and split train / α / β
- ``train/``    the LSTM estimator, its training loop, baselines and evaluation
- ``calibrate/`` the torque → PWM map and the stiffness and damping
- ``deploy/``   export to an ONNX bundle
- ``control/``  the controller runner (no torch): estimator, adaptive law, safety, log
- ``cli/``      the Typer command line, a thin layer over the library

"sources §N" in a docstring is section N of ``docs/sources.md``: the paper and the other
references each number comes from.
"""

__version__ = "0.1.0"
