"""Greater autonomy (issue 15): keep-outs from a station's geometry, camera coverage, and a
planner that turns "inspect this module" into a mission file.

One idea per module:

* :mod:`.meshbody` - triangle-mesh station bodies (loading, validation, placing in S).
* :mod:`.keepouts` - conservative keep-out ellipsoids from a mesh (CoACD + Khachiyan + exact fit).
* :mod:`.raycast` - segment/ray tests against the true geometry (primitives and meshes).
* :mod:`.surface` - area-weighted sample points (with outward normals) on a body's surface.
* :mod:`.coverage` - the contract's camera coverage of a body from a set of poses.
* :mod:`.plan` - ``qpmpc plan``: covering poses, a short route, tube radii, a mission file.
* :mod:`.mesh_station` - a station-like mesh built in code, shipped in ``missions/mesh_station``.
"""
