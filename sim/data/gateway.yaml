# Built-in station `gateway`: the APPROXIMATE Lunar Gateway geometry, in the qpmpc station format
# (shared/CONTRACT.md, "Station file"). NOT an official NASA model.
#
# Provenance: converted from the project's reference file shared/reference/gateway.yaml
# (approximate_lunar_gateway_v1; figures and their sources in shared/reference/SOURCES.md:
# ESPRIT/Lunar View size from ESA; HALO ~7 m x 3 m commonly quoted; PPE, I-Hab and airlock
# sizes, PPE solar wings and Orion ESM wing widths are estimates).
#
# Conversions done here:
#  * Only the ENABLED elements: modules PPE, HALO, LUNAR_I_HAB, ESPRIT_LUNAR_VIEW,
#    CREW_SCIENCE_AIRLOCK, ORION_CSM (cylinders); solar arrays as their panel boxes: 8 PPE port,
#    8 PPE starboard panels (not the full wing boxes) and the 4 Orion ESM wings.
#    Canadarm3 and HLS Starship are disabled in the reference and left out.
#  * Cylinders: the reference has the cylinder axis along local +x and quaternions scalar-first
#    [w,x,y,z]; here the axis is along local z and quaternions are scalar-last [x,y,z,w].
#    Each cylinder's q maps local z onto the reference `axis`:
#      axis +x -> +90 deg about y: [0, sqrt(1/2), 0, sqrt(1/2)]
#      axis +y -> -90 deg about x: [-sqrt(1/2), 0, 0, sqrt(1/2)]
#      axis +z -> identity [0, 0, 0, 1]
#  * Boxes: reference [w,x,y,z] reordered to [x,y,z,w]; the 6-digit reference components
#    (0.707107, 0.923880, 0.382683) replaced by their exact values (sqrt(1/2), cos 22.5 deg,
#    sin 22.5 deg) to 10 digits so every quaternion is unit within 1e-9.
#  * No `keep_out`: the loader derives each one, the minimum-volume axis-aligned ellipsoid
#    enclosing the shape grown by the vehicle radius (qpmpc.station.enclosing_ellipsoid).
#    The reference file's ellipsoids are not copied.
#
# Frame S: origin at the HALO centre, +x along the stack PPE -> HALO -> I-Hab -> Orion,
# +z zenith (toward ESPRIT), +y = z x x (toward the airlock). Metres.

name: approximate_lunar_gateway_v1
bodies:
  # --- pressurised modules (cylinders, axis = local z) ---
  - name: PPE   # provenance: estimate; reference axis [1.0, 0.0, 0.0]
    shape: cylinder
    center: [-6.05, 0.0, 0.0]
    q: [0.0, 0.7071067812, 0.0, 0.7071067812]
    radius: 1.5
    length: 4.5
  - name: HALO   # provenance: approx_public; reference axis [1.0, 0.0, 0.0]
    shape: cylinder
    center: [0.0, 0.0, 0.0]
    q: [0.0, 0.7071067812, 0.0, 0.7071067812]
    radius: 1.5
    length: 7.0
  - name: LUNAR_I_HAB   # provenance: estimate; reference axis [1.0, 0.0, 0.0]
    shape: cylinder
    center: [7.25, 0.0, 0.0]
    q: [0.0, 0.7071067812, 0.0, 0.7071067812]
    radius: 2.2
    length: 6.5
  - name: ESPRIT_LUNAR_VIEW   # provenance: public; reference axis [0.0, 0.0, 1.0]
    shape: cylinder
    center: [0.5, 0.0, 5.2]
    q: [0.0, 0.0, 0.0, 1.0]
    radius: 2.3
    length: 6.4
  - name: CREW_SCIENCE_AIRLOCK   # provenance: estimate; reference axis [0.0, 1.0, 0.0]
    shape: cylinder
    center: [7.25, 5.2, 0.0]
    q: [-0.7071067812, 0.0, 0.0, 0.7071067812]
    radius: 1.5
    length: 5.0
  - name: ORION_CSM   # provenance: public_rounded; reference axis [1.0, 0.0, 0.0]
    shape: cylinder
    center: [14.65, 0.0, 0.0]
    q: [0.0, 0.7071067812, 0.0, 0.7071067812]
    radius: 2.5
    length: 7.3
  # --- PPE_ROSA_PORT (provenance: estimate_with_public_anchor): panel boxes ---
  - {name: PPE_ROSA_PORT_0A, shape: box, center: [-7.8, -5.75, 0.0], size: [3.5, 5.5, 0.1], q: [0.0, 0.0, 0.0, 1.0]}
  - {name: PPE_ROSA_PORT_0F, shape: box, center: [-4.3, -5.75, 0.0], size: [3.5, 5.5, 0.1], q: [0.0, 0.0, 0.0, 1.0]}
  - {name: PPE_ROSA_PORT_1A, shape: box, center: [-7.8, -11.25, 0.0], size: [3.5, 5.5, 0.1], q: [0.0, 0.0, 0.0, 1.0]}
  - {name: PPE_ROSA_PORT_1F, shape: box, center: [-4.3, -11.25, 0.0], size: [3.5, 5.5, 0.1], q: [0.0, 0.0, 0.0, 1.0]}
  - {name: PPE_ROSA_PORT_2A, shape: box, center: [-7.8, -16.75, 0.0], size: [3.5, 5.5, 0.1], q: [0.0, 0.0, 0.0, 1.0]}
  - {name: PPE_ROSA_PORT_2F, shape: box, center: [-4.3, -16.75, 0.0], size: [3.5, 5.5, 0.1], q: [0.0, 0.0, 0.0, 1.0]}
  - {name: PPE_ROSA_PORT_3A, shape: box, center: [-7.8, -22.25, 0.0], size: [3.5, 5.5, 0.1], q: [0.0, 0.0, 0.0, 1.0]}
  - {name: PPE_ROSA_PORT_3F, shape: box, center: [-4.3, -22.25, 0.0], size: [3.5, 5.5, 0.1], q: [0.0, 0.0, 0.0, 1.0]}
  # --- PPE_ROSA_STBD (provenance: estimate_with_public_anchor): panel boxes ---
  - {name: PPE_ROSA_STBD_0A, shape: box, center: [-7.8, 5.75, 0.0], size: [3.5, 5.5, 0.1], q: [0.0, 0.0, 0.0, 1.0]}
  - {name: PPE_ROSA_STBD_0F, shape: box, center: [-4.3, 5.75, 0.0], size: [3.5, 5.5, 0.1], q: [0.0, 0.0, 0.0, 1.0]}
  - {name: PPE_ROSA_STBD_1A, shape: box, center: [-7.8, 11.25, 0.0], size: [3.5, 5.5, 0.1], q: [0.0, 0.0, 0.0, 1.0]}
  - {name: PPE_ROSA_STBD_1F, shape: box, center: [-4.3, 11.25, 0.0], size: [3.5, 5.5, 0.1], q: [0.0, 0.0, 0.0, 1.0]}
  - {name: PPE_ROSA_STBD_2A, shape: box, center: [-7.8, 16.75, 0.0], size: [3.5, 5.5, 0.1], q: [0.0, 0.0, 0.0, 1.0]}
  - {name: PPE_ROSA_STBD_2F, shape: box, center: [-4.3, 16.75, 0.0], size: [3.5, 5.5, 0.1], q: [0.0, 0.0, 0.0, 1.0]}
  - {name: PPE_ROSA_STBD_3A, shape: box, center: [-7.8, 22.25, 0.0], size: [3.5, 5.5, 0.1], q: [0.0, 0.0, 0.0, 1.0]}
  - {name: PPE_ROSA_STBD_3F, shape: box, center: [-4.3, 22.25, 0.0], size: [3.5, 5.5, 0.1], q: [0.0, 0.0, 0.0, 1.0]}
  # --- ORION_ESM_WINGS (provenance: estimate_with_public_anchor): panel boxes ---
  - {name: ORION_ESM_WING_0, shape: box, center: [16.3, 4.243, 4.243], size: [2.0, 7.0, 0.05], q: [0.3826834324, 0.0, 0.0, 0.9238795325]}
  - {name: ORION_ESM_WING_1, shape: box, center: [16.3, -4.243, 4.243], size: [2.0, 7.0, 0.05], q: [0.9238795325, 0.0, 0.0, 0.3826834324]}
  - {name: ORION_ESM_WING_2, shape: box, center: [16.3, -4.243, -4.243], size: [2.0, 7.0, 0.05], q: [0.9238795325, 0.0, 0.0, -0.3826834324]}
  - {name: ORION_ESM_WING_3, shape: box, center: [16.3, 4.243, -4.243], size: [2.0, 7.0, 0.05], q: [0.3826834324, 0.0, 0.0, -0.9238795325]}
