"""The edge of graspd: hand, camera and wrist interfaces and their drivers.

Radians and SI units at every interface; raw 0..255 values and CAN frames never leave here.
"""
