# Station `outpost`: a small station of our own (NOT a real spacecraft), for the benchmark
# suite's "different station" class (issue 11). A 6 m core module along +x, a spherical node at
# its +x end with a docked capsule on +y, and two solar array wings on the core's aft end
# along +-z. Frame S: origin at the core's centre, +x along the stack. Metres.
# No `keep_out`: the loader derives each ellipsoid from the shape grown by the vehicle radius.
name: outpost
bodies:
  - name: CORE
    shape: cylinder
    center: [0.0, 0.0, 0.0]
    q: [0.0, 0.7071067812, 0.0, 0.7071067812]   # local z -> S x
    radius: 1.2
    length: 6.0
  - name: NODE
    shape: sphere
    center: [4.0, 0.0, 0.0]
    radius: 1.0
  - name: CAPSULE
    shape: capsule
    center: [4.0, 2.4, 0.0]
    q: [-0.7071067812, 0.0, 0.0, 0.7071067812]  # local z -> S y
    radius: 0.6
    length: 1.2
  - {name: ARRAY_ZENITH, shape: box, center: [-2.0, 0.0, 4.3], size: [1.6, 0.05, 5.0], q: [0.0, 0.0, 0.0, 1.0]}
  - {name: ARRAY_NADIR, shape: box, center: [-2.0, 0.0, -4.3], size: [1.6, 0.05, 5.0], q: [0.0, 0.0, 0.0, 1.0]}
