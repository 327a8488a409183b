"""Pure perception: RGB-D frame to object and scene models (the paper's BVH-AABB module).

No I/O, no asyncio, no sockets: arrays and settings in, frozen dataclasses out.
"""
