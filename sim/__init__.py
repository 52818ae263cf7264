"""MuJoCo drone simulator: the quadrotor, a stabilize-mode flight-controller model fed by SBUS
bytes, battery, disturbances, sensors, a receiver model with faults, and Gymnasium envs."""
