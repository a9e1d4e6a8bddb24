"""Fixed vocabulary of the synthetic nuScenes generator: classes, attributes, visibility, sensor rig.

Everything here is plain data (tuples of tuples) so that the generator, its tests and
``docs/synth.md`` read the same numbers. Values are nuScenes-like, not nuScenes-exact: the
rig is close to the real v1.0 calibration of log ``n015``, class sizes are close to the
dataset's per-class mean ``[w, l, h]`` in metres.
"""

from __future__ import annotations

import hashlib

__all__ = [
    "CATEGORIES",
    "CATEGORY_NAMES",
    "ATTRIBUTES",
    "VISIBILITY",
    "CAMERAS",
    "LIDAR",
    "RADAR",
    "LOCATIONS",
    "IMAGE_SIZE",
    "fixed_token",
]

# name, mean size [w, l, h] (m), relative frequency, motion group, attribute group
#   motion group: "vehicle", "cycle", "pedestrian", "animal", "static"
#   attribute group: "vehicle", "cycle", "pedestrian" or "" (no attribute, as in nuScenes)
CATEGORIES: tuple[tuple[str, tuple[float, float, float], float, str, str], ...] = (
    ("human.pedestrian.adult", (0.67, 0.73, 1.77), 15.0, "pedestrian", "pedestrian"),
    ("human.pedestrian.child", (0.51, 0.53, 1.38), 0.5, "pedestrian", "pedestrian"),
    ("human.pedestrian.wheelchair", (0.70, 1.10, 1.30), 0.2, "pedestrian", "pedestrian"),
    ("human.pedestrian.stroller", (0.63, 0.95, 1.15), 0.3, "pedestrian", "pedestrian"),
    ("human.pedestrian.personal_mobility", (0.62, 1.20, 1.70), 0.3, "pedestrian", "pedestrian"),
    ("human.pedestrian.police_officer", (0.72, 0.73, 1.83), 0.3, "pedestrian", "pedestrian"),
    ("human.pedestrian.construction_worker", (0.69, 0.75, 1.76), 2.0, "pedestrian", "pedestrian"),
    ("animal", (0.36, 0.73, 0.51), 0.3, "animal", ""),
    ("vehicle.car", (1.95, 4.62, 1.73), 35.0, "vehicle", "vehicle"),
    ("vehicle.motorcycle", (0.77, 2.11, 1.47), 2.0, "cycle", "cycle"),
    ("vehicle.bicycle", (0.61, 1.70, 1.28), 2.0, "cycle", "cycle"),
    ("vehicle.bus.bendy", (2.94, 17.00, 3.45), 0.3, "vehicle", "vehicle"),
    ("vehicle.bus.rigid", (2.94, 11.19, 3.47), 1.5, "vehicle", "vehicle"),
    ("vehicle.truck", (2.51, 6.93, 2.84), 6.0, "vehicle", "vehicle"),
    ("vehicle.construction", (2.73, 6.37, 3.19), 1.5, "vehicle", "vehicle"),
    ("vehicle.emergency.ambulance", (2.35, 6.54, 2.73), 0.2, "vehicle", "vehicle"),
    ("vehicle.emergency.police", (2.00, 5.00, 1.66), 0.3, "vehicle", "vehicle"),
    ("vehicle.trailer", (2.90, 12.29, 3.87), 1.5, "vehicle", "vehicle"),
    ("movable_object.barrier", (2.53, 0.50, 0.98), 8.0, "static", ""),
    ("movable_object.trafficcone", (0.41, 0.41, 1.07), 7.0, "static", ""),
    ("movable_object.pushable_pullable", (0.60, 0.70, 1.05), 2.0, "static", ""),
    ("movable_object.debris", (0.49, 0.92, 0.30), 0.5, "static", ""),
    ("static_object.bicycle_rack", (2.00, 6.00, 1.20), 1.0, "static", ""),
)
CATEGORY_NAMES: tuple[str, ...] = tuple(c[0] for c in CATEGORIES)

_CATEGORY_DESCRIPTIONS = {
    "human": "Pedestrian or person using a mobility device.",
    "animal": "All animals, e.g. cats, rats, dogs, deer, birds.",
    "vehicle": "Vehicle of the given type.",
    "movable_object": "Object that can be moved by a pedestrian or a vehicle.",
    "static_object": "Area or device for parking bicycles.",
}


def category_description(name: str) -> str:
    """A short description for a category name (the first dotted part picks it)."""
    return _CATEGORY_DESCRIPTIONS[name.split(".")[0]]


# attribute name, group, description (the 8 nuScenes attributes)
ATTRIBUTES: tuple[tuple[str, str, str], ...] = (
    ("vehicle.moving", "vehicle", "Vehicle is moving."),
    ("vehicle.stopped", "vehicle",
     "Vehicle, with a driver/rider in/on it, is currently stationary but has an intent to move."),
    ("vehicle.parked", "vehicle",
     "Vehicle is stationary (usually for longer duration) with no immediate intent to move."),
    ("cycle.with_rider", "cycle", "There is someone riding a bicycle or motorcycle."),
    ("cycle.without_rider", "cycle", "There is NO rider on a bicycle or motorcycle."),
    ("pedestrian.sitting_lying_down", "pedestrian", "The human is sitting or lying down."),
    ("pedestrian.standing", "pedestrian", "The human is standing."),
    ("pedestrian.moving", "pedestrian", "The human is moving."),
)

# token, level, description (the real nuScenes visibility table)
VISIBILITY: tuple[tuple[str, str, str], ...] = (
    ("1", "v0-40", "visibility of whole object is between 0 and 40%"),
    ("2", "v40-60", "visibility of whole object is between 40 and 60%"),
    ("3", "v60-80", "visibility of whole object is between 60 and 80%"),
    ("4", "v80-100", "visibility of whole object is between 80 and 100%"),
)

IMAGE_SIZE = (900, 1600)  # (H, W) px of every camera

# channel, position in the ego frame (m), yaw of the optical axis about ego +z (deg, 0 = ego +x),
# focal length (px), principal point (cx, cy) (px), firing offset after the LiDAR keyframe (s)
CAMERAS: tuple[tuple[str, tuple[float, float, float], float, float, tuple[float, float], float], ...] = (
    ("CAM_FRONT", (1.7008, 0.0159, 1.5110), 0.0, 1266.42, (816.27, 491.51), 0.012),
    ("CAM_FRONT_RIGHT", (1.5508, -0.4934, 1.4957), -55.0, 1260.85, (807.97, 495.33), 0.020),
    ("CAM_FRONT_LEFT", (1.5239, 0.4946, 1.5093), 55.0, 1272.60, (826.62, 479.75), 0.004),
    ("CAM_BACK", (0.0283, 0.0035, 1.5791), 180.0, 809.22, (829.22, 481.78), -0.037),
    ("CAM_BACK_LEFT", (1.0357, 0.4848, 1.5910), 110.0, 1256.75, (792.11, 492.78), -0.004),
    ("CAM_BACK_RIGHT", (1.0149, -0.4806, 1.5624), -110.0, 1259.51, (807.25, 501.20), 0.037),
)

# LIDAR_TOP: position (m) and rotation (w, x, y, z) of the real nuScenes mount: the sensor's
# x axis points to the ego's right, y forward, z up (yaw ~ -90 deg).
LIDAR = ("LIDAR_TOP", (0.9437, 0.0, 1.8402), (0.70780, -0.00649, 0.01065, -0.70631))
LIDAR_ELEVATIONS_DEG = (-30.67, 10.67)  # 32 beams, evenly spaced (HDL-32E-like)
LIDAR_BEAMS = 32
LIDAR_AZIMUTHS = 1084  # points per beam per revolution
LIDAR_MAX_RANGE = 70.0  # m

# RADAR_FRONT: position (m), yaw (deg), half field of view (deg), max range (m)
RADAR = ("RADAR_FRONT", (3.412, 0.0, 0.5), 0.0, 60.0, 100.0)

# location, log vehicle, date captured
LOCATIONS: tuple[tuple[str, str, str], ...] = (
    ("singapore-onenorth", "n015", "2018-07-24"),
    ("boston-seaport", "n008", "2018-08-01"),
    ("singapore-queenstown", "n015", "2018-08-02"),
    ("singapore-hollandvillage", "n015", "2018-08-06"),
)


def fixed_token(kind: str, name: str) -> str:
    """A 32-hex-digit token that depends only on (kind, name): the same in every synthetic set."""
    return hashlib.md5(f"depthlabels-synth/{kind}/{name}".encode()).hexdigest()
