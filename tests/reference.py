"""Independent scalar implementations of the paper's laws, read as
docs/reading_of_the_paper.md reads them.

Written case by case with if/else, straight from the equations, sharing no code with
mmopt.laws: the tests compare the two.
"""

import math

import numpy as np


def arm_gain(x, y, z, b):
    rho = math.hypot(x, y)
    d = math.hypot(x, y, z)
    if rho < b.r_la:
        return -1.0
    if b.r_la <= rho <= b.r_lg:
        return -(b.r_lg - rho) / (b.r_lg - b.r_la)
    if b.r_ug <= d <= b.r_ua:
        return (d - b.r_ug) / (b.r_ua - b.r_ug)
    if d > b.r_ua:
        return 1.0
    return 0.0


def _unit_xy(x, y, zero=(1.0, 0.0)):
    """(x, y) / |(x, y)|, scaled first so that a subnormal vector still has unit length."""
    m = max(abs(x), abs(y))
    if m == 0.0:
        return zero
    x, y = x / m, y / m
    rho = math.hypot(x, y)
    return x / rho, y / rho


def arm_coordination(r, b, v_max):
    x, y, z = map(float, r)
    n = _unit_xy(x, y)
    g = arm_gain(x, y, z, b)
    return np.array([g * v_max * n[0], g * v_max * n[1], 0.0])


def obstacle_repulsion(r, f, v_max):
    x, y = float(r[0]), float(r[1])
    dist = math.hypot(x, y)
    if dist < f.r_l:
        g = 1.0
    elif dist < f.r_u:
        g = (f.r_u - dist) / (f.r_u - f.r_l)
    else:
        g = 0.0
    u = _unit_xy(x, y)
    return np.array([-g * v_max * u[0], -g * v_max * u[1], 0.0])


def coordination_factor(r, b):
    x, y, z = map(float, r)
    rho = math.hypot(x, y)
    d = math.hypot(x, y, z)
    if rho <= b.r_min:
        low = 0.0
    elif rho < b.r_lg:
        low = 1.0 - (b.r_lg - rho) / (b.r_lg - b.r_min)
    else:
        low = 1.0
    if d >= b.r_max:
        up = 0.0
    elif d > b.r_ug:
        up = (b.r_max - d) / (b.r_max - b.r_ug)
    else:
        up = 1.0
    return min(low, up)
