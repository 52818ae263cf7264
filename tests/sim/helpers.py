import math

from sim.battery import BatteryConfig
from sim.disturbances import DisturbanceConfig
from sim.simulator import SimConfig, Simulator

IDEAL_BATTERY = BatteryConfig(series_resistance_ohm=0.0, polarization_resistance_ohm=0.0, capacity_ah=1000.0)


def quiet_sim(seed=0, **kw) -> Simulator:
    """No disturbances, an ideal battery, no sensors: the bare FC + physics + SBUS path."""
    cfg = SimConfig(disturbances=DisturbanceConfig.none(), battery=IDEAL_BATTERY, t265=None, imu=None, barometer=None, **kw)
    return Simulator(cfg, seed=seed)


def sbus_exact_throttle(u: float) -> float:
    """Normalized throttle stick whose SBUS count gives collective closest to u (0..1)."""
    us = 988.0 + u * 1024.0
    raw = round((us - 880.0) / 0.625)
    us_q = raw * 0.625 + 880.0
    return (us_q - 1500.0) / 512.0


def tilt_deg(qpos) -> float:
    return math.degrees(math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (qpos[4] ** 2 + qpos[5] ** 2)))))
