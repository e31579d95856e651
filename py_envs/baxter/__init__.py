"""Baxter's peg-in-tube insertion (paper Sec. V-B): one task layer over a MuJoCo twin or the real robot.

- `arm`, `kinematics`: the right arm's URDF numbers and its forward kinematics (the spec's chain).
- `geometry`, `camera`, `reward`, `task`: the task, shared by both backends; `envelope`: how far
  one step can carry the hand (the hard envelope's margin).
- `twin_model`, `twin`: the MuJoCo twin (`py_envs/BaxterInsertionTwin-v0`).
- `hardware`, `rosbridge`, `tof`, `real`: the real robot (`py_envs/BaxterInsertion-v0`).
- `demo`, `collect`: the scripted demonstrator and the demonstration collection.
Importing this package imports none of them: the twin needs MuJoCo, the robot roslibpy.
"""
