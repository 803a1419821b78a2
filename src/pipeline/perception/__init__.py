"""Geometry of measured clouds: registering scans onto the CAD surface, fitting cut planes.

Pure: arrays and meshes in, arrays out; nothing here reads files or logs.
"""
