"""The AUBO-i5 arm with a two-finger stand-in gripper: its model, kinematics and URDF.

:mod:`bevgrasp_cli.robot.kinematics` is plain numpy (forward and inverse kinematics, joint
limits, the controller's base offset); ``aubo_i5.urdf`` beside it is the same arm for a
simulator. Every pose is in the URDF ``base_link`` frame unless a name says otherwise
(``docs/conventions.md``).
"""
