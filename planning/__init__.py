"""Pure grasp planning: hand kinematic model, collision model, RRT*, scoring, IK, trajectories.

No I/O, no asyncio, no sockets: settings and arrays in, frozen dataclasses out.
"""
