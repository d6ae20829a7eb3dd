# A station-like outpost built in code by sim/autonomy/mesh_station.py (no downloads):
# a node, two modules (solids of revolution with docking necks), a truss, two radiators
# and two solar arrays, each an STL mesh beside this file. NOT a real station.
# keep_out: conservative ellipsoids from sim/autonomy/keepouts.py for a vehicle radius of 0.3 m
# (CoACD seed 0; every face grown by the radius lies inside one of its body's ellipsoids):
#   NODE: 1 ellipsoid(s) from 1 CoACD part(s); they add 3% volume over the mesh grown by 0.3 m (27.98 m^3; Monte Carlo, 40000 samples)
#   HAB_A: 1 ellipsoid(s) from 3 CoACD part(s); they add 42% volume over the mesh grown by 0.3 m (116.22 m^3; Monte Carlo, 40000 samples)
#   LAB_B: 1 ellipsoid(s) from 3 CoACD part(s); they add 32% volume over the mesh grown by 0.3 m (63.48 m^3; Monte Carlo, 40000 samples)
#   TRUSS: 2 ellipsoid(s) from 2 CoACD part(s); they add 101% volume over the mesh grown by 0.3 m (41.01 m^3; Monte Carlo, 40000 samples)
#   RADIATOR_P: 1 ellipsoid(s) from 1 CoACD part(s); they add 119% volume over the mesh grown by 0.3 m (10.04 m^3; Monte Carlo, 40000 samples)
#   RADIATOR_S: 1 ellipsoid(s) from 1 CoACD part(s); they add 119% volume over the mesh grown by 0.3 m (10.04 m^3; Monte Carlo, 40000 samples)
#   ARRAY_P: 1 ellipsoid(s) from 1 CoACD part(s); they add 120% volume over the mesh grown by 0.3 m (12.57 m^3; Monte Carlo, 40000 samples)
#   ARRAY_S: 1 ellipsoid(s) from 1 CoACD part(s); they add 120% volume over the mesh grown by 0.3 m (12.57 m^3; Monte Carlo, 40000 samples)
name: mesh-outpost
bodies:
  - name: NODE
    shape: mesh
    file: node.stl
    center: [0, 0, 0]
    q: [0, 0, 0, 1]
    keep_out:
      - {center: [-5.158834436e-07, -0.0005038443807, 0.0006700060219], semi_axes: [1.901694981, 1.901120276, 1.900651928], q: [-0.7073080903, -9.829704877e-08, -2.37502094e-07, 0.7069054147]}
  - name: HAB_A
    shape: mesh
    file: hab_a.stl
    center: [6.1, 0, 0]
    q: [0, 0.7071067812, 0, 0.7071067812]
    keep_out:
      - {center: [6.100639505, -0.001075065436, -0.0007381634169], semi_axes: [5.169004244, 2.759932181, 2.759614749], q: [0.3829731682, 3.374011786e-05, 5.998342761e-05, 0.9237594642]}
  - name: LAB_B
    shape: mesh
    file: lab_b.stl
    center: [-5.1, 0, 0]
    q: [0, 0.7071067812, 0, 0.7071067812]
    keep_out:
      - {center: [-5.099986861, -0.0007982532778, -0.0001310583467], semi_axes: [3.489435228, 2.386826653, 2.386527382], q: [0.3830801983, 0.0001303156593, 0.0001240190399, 0.9237150693]}
  - name: TRUSS
    shape: mesh
    file: truss.stl
    center: [0, 0, 2.1]
    q: [0, 0, 0, 1]
    keep_out:
      - {center: [-3.389806649e-05, -0.001701500891, 11.49962039], semi_axes: [11.09520726, 1.030329605, 1.030133113], q: [0.2705166592, -0.2704993971, -0.6533313061, 0.6533062205]}
      - {center: [0.0001037607904, -0.0002389262836, 6.601113398], semi_axes: [8.381199318, 1.028353261, 1.027685697], q: [-0.2705867585, -0.6532911401, -0.2706204083, 0.6532672401]}
  - name: RADIATOR_P
    shape: mesh
    file: radiator_p.stl
    center: [0, -1.5, 6.5]
    q: [0, 0, 0, 1]
    keep_out:
      - {center: [0.0002034774627, -1.499964291, 6.500490612], semi_axes: [3.505720818, 2.629290606, 0.569679619], q: [0.500058802, -0.4999813897, 0.4999019838, 0.5000578078]}
  - name: RADIATOR_S
    shape: mesh
    file: radiator_s.stl
    center: [0, 1.5, 6.5]
    q: [0, 0, 0, 1]
    keep_out:
      - {center: [0.0002034774627, 1.500035709, 6.500490612], semi_axes: [3.505720818, 2.629290606, 0.569679619], q: [0.500058802, -0.4999813897, 0.4999019838, 0.5000578078]}
  - name: ARRAY_P
    shape: mesh
    file: array_p.stl
    center: [0, -9.4, 11.5]
    q: [0, 0, 0, 1]
    keep_out:
      - {center: [-0.0002296004948, -9.399512264, 11.49989006], semi_axes: [5.265994819, 2.194163975, 0.5704805247], q: [3.542466657e-05, 1.794447793e-05, -0.7072140569, 0.7069994881]}
  - name: ARRAY_S
    shape: mesh
    file: array_s.stl
    center: [0, 9.4, 11.5]
    q: [0, 0, 0, 1]
    keep_out:
      - {center: [-0.0002296004948, 9.400487736, 11.49989006], semi_axes: [5.265994819, 2.194163975, 0.5704805247], q: [3.542466657e-05, 1.794447793e-05, -0.7072140569, 0.7069994881]}
