// Conical-bottom hopper (metres), axis along z through x = y = 0:
//   outlet disc of diameter 0.04 at z = 0,
//   frustum widening to diameter 0.20 at z = 0.15,
//   cylinder of diameter 0.20 from z = 0.15 to z = 0.40, top disc at z = 0.40.
// Same solid as hopper.stl.
//   Physical Surface "outlet" : bottom disc, z = 0
//   Physical Surface "top"    : top disc, z = 0.40
//   Physical Surface "wall"   : frustum and cylinder sides
//   Physical Volume  "fluid"
// Mesh size: gmsh -setnumber h_max 0.005 hopper.geo -2
// (or gmsh.option.setNumber("Mesh.MeshSizeMax", ...) after gmsh.open).
SetFactory("OpenCASCADE");

DefineConstant[ h_max = {0.01, Name "Parameters/Mesh size max (m)"} ];
Mesh.MeshSizeMax = h_max;

D = 0.20;       // vessel diameter
D_out = 0.04;   // outlet diameter
Z_cone = 0.15;  // top of the frustum
Z_top = 0.40;   // top of the cylinder
R = D / 2;
R_out = D_out / 2;
e = 1e-3 * D;

Cone(1) = {0, 0, 0, 0, 0, Z_cone, R_out, R};
Cylinder(2) = {0, 0, Z_cone, 0, 0, Z_top - Z_cone, R};
v() = BooleanUnion{ Volume{1}; Delete; }{ Volume{2}; Delete; };

outlet() = Surface In BoundingBox{-R_out - e, -R_out - e, -e, R_out + e, R_out + e, e};
top() = Surface In BoundingBox{-R - e, -R - e, Z_top - e, R + e, R + e, Z_top + e};
wall() = Abs(Boundary{ Volume{v()}; });
wall() -= {outlet(), top()};

Physical Surface("outlet") = {outlet()};
Physical Surface("top") = {top()};
Physical Surface("wall") = {wall()};
Physical Volume("fluid") = {v()};
