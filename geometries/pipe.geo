// Pipe for Hagen-Poiseuille tests (metres): diameter 0.02, length 0.10,
// centred at the origin, axis along (1, 0.3, 0.2) normalised, so that the
// pipe is aligned with no grid axis.
//   Physical Surface "inlet"  : end disc centred at -L/2 * axis
//   Physical Surface "outlet" : end disc centred at +L/2 * axis
//   Physical Surface "wall"   : side
//   Physical Volume  "fluid"
// Mesh size: gmsh -setnumber h_max 0.002 pipe.geo -2  (see also n_curv)
// (or gmsh.option.setNumber("Mesh.MeshSizeMax", ...) after gmsh.open).
SetFactory("OpenCASCADE");

DefineConstant[ h_max = {0.004, Name "Parameters/Mesh size max (m)"} ];
Mesh.MeshSizeMax = h_max;
// The pipe is thin: also keep at least 32 elements around the circumference
// whatever h_max is, so the cross-section stays round (set to 0 to turn off).
DefineConstant[ n_curv = {32, Name "Parameters/Elements per 2 Pi of curvature"} ];
Mesh.MeshSizeFromCurvature = n_curv;

D = 0.02;
L = 0.10;
R = D / 2;
n = Sqrt(1 + 0.3^2 + 0.2^2);
ax = 1 / n;
ay = 0.3 / n;
az = 0.2 / n;

Cylinder(1) = {-L/2*ax, -L/2*ay, -L/2*az, L*ax, L*ay, L*az, R};

// An end disc lies within R of its centre; a box of half-width 1.5 R around
// the centre holds the whole disc and no other surface (the side spans L).
b = 1.5 * R;
inlet() = Surface In BoundingBox{-L/2*ax - b, -L/2*ay - b, -L/2*az - b,
                                 -L/2*ax + b, -L/2*ay + b, -L/2*az + b};
outlet() = Surface In BoundingBox{L/2*ax - b, L/2*ay - b, L/2*az - b,
                                  L/2*ax + b, L/2*ay + b, L/2*az + b};
wall() = Abs(Boundary{ Volume{1}; });
wall() -= {inlet(), outlet()};

Physical Surface("inlet") = {inlet()};
Physical Surface("outlet") = {outlet()};
Physical Surface("wall") = {wall()};
Physical Volume("fluid") = {1};
