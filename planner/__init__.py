"""Pure numerics of swarmtrack: models, beliefs, the target UKF, formation and control.

Notation used across the package (ENU world frame, metres, radians, seconds):

- UAV state ``s = [x, y, z, φ, β]`` (pitch φ, yaw β counter-clockwise from east), shape ``[5]``.
- UAV input ``u = [V, φ̇, β̇]``, shape ``[3]``.
- Tracker's target state ``x = [x, y, θ, V, ω]``, shape ``[5]``.
- Radar measurement ``z = [range, azimuth, elevation]`` in the UAV body frame, shape ``[3]``.

Nothing in this package performs I/O or imports ``gcs``, ``vehicle_sim`` or ``api``.
"""
