"""highD's columns (name, kind, required) per table, its driving directions and how lane markings are written."""

from __future__ import annotations

# (name, kind, required). kind: "int", "float", "str" or "list" (';'-separated floats).
TRACKS_COLUMNS = [
    ("frame", "int", True),
    ("id", "int", True),
    ("x", "float", True),
    ("y", "float", True),
    ("width", "float", True),
    ("height", "float", True),
    ("xVelocity", "float", True),
    ("yVelocity", "float", True),
    ("xAcceleration", "float", True),
    ("yAcceleration", "float", True),
    ("frontSightDistance", "float", False),
    ("backSightDistance", "float", False),
    ("dhw", "float", False),
    ("thw", "float", False),
    ("ttc", "float", False),
    ("precedingXVelocity", "float", False),
    ("precedingId", "int", False),
    ("followingId", "int", False),
    ("leftPrecedingId", "int", False),
    ("leftAlongsideId", "int", False),
    ("leftFollowingId", "int", False),
    ("rightPrecedingId", "int", False),
    ("rightAlongsideId", "int", False),
    ("rightFollowingId", "int", False),
    ("laneId", "int", True),
]
TRACKS_META_COLUMNS = [
    ("id", "int", True),
    ("width", "float", True),
    ("height", "float", True),
    ("initialFrame", "int", True),
    ("finalFrame", "int", True),
    ("numFrames", "int", True),
    ("class", "str", True),
    ("drivingDirection", "int", True),
    ("traveledDistance", "float", False),
    ("minXVelocity", "float", False),
    ("maxXVelocity", "float", False),
    ("meanXVelocity", "float", False),
    ("minDHW", "float", False),
    ("minTHW", "float", False),
    ("minTTC", "float", False),
    ("numLaneChanges", "int", False),
]
RECORDING_META_COLUMNS = [
    ("id", "int", True),
    ("frameRate", "int", True),
    ("locationId", "int", False),
    ("speedLimit", "float", False),
    ("month", "str", False),
    ("weekDay", "str", False),
    ("startTime", "str", False),
    ("duration", "float", False),
    ("totalDrivenDistance", "float", False),
    ("totalDrivenTime", "float", False),
    ("numVehicles", "int", False),
    ("numCars", "int", False),
    ("numTrucks", "int", False),
    ("upperLaneMarkings", "list", True),
    ("lowerLaneMarkings", "list", True),
]
SCHEMAS = {"tracks": TRACKS_COLUMNS, "tracksMeta": TRACKS_META_COLUMNS, "recordingMeta": RECORDING_META_COLUMNS}

DRIVING_DIRECTIONS = (1, 2)


def parse_markings(text: str) -> list[float]:
    return [float(v) for v in str(text).split(";") if v.strip()]


def format_markings(values) -> str:
    return ";".join(f"{v:.2f}" for v in values)


# Vehicle classes highD writes (and every converter maps onto: NGSIM's motorcycles become Car).
CLASSES = ("Car", "Truck")
# Plausible box sizes in metres: `width` is a vehicle's length, `height` its width (highD's naming). The
# longest EU road train is 25.25 m and the widest vehicle allowed on a road 2.60 m; the bounds leave room
# for a tracker's box, and catch a column of speeds, of zeros or of another quantity read as a size.
LENGTH_RANGE_M = (0.5, 30.0)
WIDTH_RANGE_M = (0.3, 4.0)
