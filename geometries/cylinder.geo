// Cylindrical fluidized bed (metres): diameter 0.10, height 0.40,
// axis along z, base centre at the origin (z from 0 to 0.40).
// Same solid as cylinder.stl.
//   Physical Surface "inlet"  : bottom disc, z = 0
//   Physical Surface "outlet" : top disc, z = 0.40
//   Physical Surface "wall"   : side
//   Physical Volume  "fluid"
// Mesh size: gmsh -setnumber h_max 0.005 cylinder.geo -2
// (or gmsh.option.setNumber("Mesh.MeshSizeMax", ...) after gmsh.open).
SetFactory("OpenCASCADE");

DefineConstant[ h_max = {0.01, Name "Parameters/Mesh size max (m)"} ];
Mesh.MeshSizeMax = h_max;

D = 0.10;
H = 0.40;
R = D / 2;
e = 1e-3 * D;  // margin for the selection boxes

Cylinder(1) = {0, 0, 0, 0, 0, H, R};

// Select the discs by bounding box (an entity is taken only if its whole
// bounding box lies inside the given box).
inlet() = Surface In BoundingBox{-R - e, -R - e, -e, R + e, R + e, e};
outlet() = Surface In BoundingBox{-R - e, -R - e, H - e, R + e, R + e, H + e};
wall() = Abs(Boundary{ Volume{1}; });
wall() -= {inlet(), outlet()};

Physical Surface("inlet") = {inlet()};
Physical Surface("outlet") = {outlet()};
Physical Surface("wall") = {wall()};
Physical Volume("fluid") = {1};
