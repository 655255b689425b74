"""Beacon homing: robots drive to beacons that have room and park there."""
