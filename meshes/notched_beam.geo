// notched_beam.geo -- single-edge-notched (SEN) beam in four-point shear, thesis 5.6.5.
//
// The specimen of Schlangen's experiments (Schlangen 1993, "Experimental and numerical
// analysis of fracture processes in concrete", PhD thesis TU Delft, also Heron 38(2);
// Schlangen & Garboczi 1997, Eng. Fract. Mech. 57:319-332), the same set-up as the
// SEN beam of Arrea & Ingraffea (1982) / Rots & de Borst used in many crack-path
// benchmarks (e.g. Geers, de Borst & Peerlings 2000, Eng. Fract. Mech. 65:247-261):
//   beam 440 mm x 100 mm (100 mm thick out of plane; here plane strain, unit thickness),
//   notch at mid-span on the TOP face, 20 mm deep and 5 mm wide (flat-bottomed saw cut),
//   loads on the top face, supports on the bottom face, anti-symmetric about mid-span:
//     load_inner     top,    20 mm LEFT  of mid-span, carries 10/11 of the total load F
//     load_outer     top,   200 mm RIGHT of mid-span, carries  1/11 of F
//     support_inner  bottom, 20 mm RIGHT of mid-span, reacts  10/11 of F
//     support_outer  bottom,200 mm LEFT  of mid-span, reacts   1/11 of F
//   With the 1:10 ratio the bending moment at the notch is zero (pure shear there:
//   M(x) = -9 F x / 11 between the inner points, x from mid-span), and the crack runs
//   from the notch tip down to the bottom face right of support_inner.
// The notch width (5 mm) and the side of the notch are the values commonly reproduced
// from those sources; the sources themselves were not at hand when this was written,
// so check them against the papers before drawing quantitative conclusions.
// Loads and supports are steel platens of width `plate`, modelled as short curves (a
// force on a curve group is spread uniformly along it).
// Coordinates: x in [0, L] (mid-span at L/2), y in [0, H], metres.
//
// Parameters:
//   L            length [m]                                   default 0.44
//   H            depth [m]                                    default 0.10
//   notch_depth  [m]                                          default 0.020
//   notch_width  [m]                                          default 0.005
//   a_inner      distance of inner load/support from mid-span [m]  default 0.020
//   a_outer      distance of outer load/support from mid-span [m]  default 0.200
//   plate        width of each load/support platen [m]        default 0.010
//   crack_zone   width of the refined band centred on the notch [m] default 0.10
//                (the thesis graded its discs toward this zone)
//   h            element size away from the crack zone [m]    default 0.01
//   h_fine       element size inside the crack zone [m]       default 0.0025
//                (`mesh_geo(size=s)` scales both by s / h)
//
// Physical groups: load_inner, load_outer, support_inner, support_outer (curves),
// notch (the three notch faces), left_end, right_end (curves), domain (surface).
// Area: L H - notch_depth notch_width = 0.0439 m^2 with the defaults.

DefineConstant[
  L = {0.44, Name "Parameters/L length [m]"},
  H = {0.10, Name "Parameters/H depth [m]"},
  notch_depth = {0.020, Name "Parameters/notch_depth [m]"},
  notch_width = {0.005, Name "Parameters/notch_width [m]"},
  a_inner = {0.020, Name "Parameters/a_inner [m]"},
  a_outer = {0.200, Name "Parameters/a_outer [m]"},
  plate = {0.010, Name "Parameters/plate platen width [m]"},
  crack_zone = {0.10, Name "Parameters/crack_zone refined band width [m]"},
  h = {0.01, Name "Parameters/h element size [m]"},
  h_fine = {0.0025, Name "Parameters/h_fine element size near the notch [m]"}
];

// Refuse parameter sets that would make overlapping or inverted boundary pieces.
If (plate <= 0 || notch_width <= 0 || notch_depth <= 0 || notch_depth >= H)
  Error("notched_beam.geo: need plate > 0, notch_width > 0, 0 < notch_depth < H");
EndIf
If (a_inner - plate / 2 <= notch_width / 2 || a_outer - a_inner <= plate || a_outer + plate / 2 >= L / 2)
  Error("notched_beam.geo: need notch_width/2 < a_inner - plate/2, a_outer - a_inner > plate, a_outer + plate/2 < L/2");
EndIf

xm = L / 2;

// Bottom face, left to right.
Point(1) = {0, 0, 0, h};
Point(2) = {xm - a_outer - plate / 2, 0, 0, h};
Point(3) = {xm - a_outer + plate / 2, 0, 0, h};
Point(4) = {xm + a_inner - plate / 2, 0, 0, h};
Point(5) = {xm + a_inner + plate / 2, 0, 0, h};
Point(6) = {L, 0, 0, h};
// Top face, right to left, with the notch.
Point(7) = {L, H, 0, h};
Point(8) = {xm + a_outer + plate / 2, H, 0, h};
Point(9) = {xm + a_outer - plate / 2, H, 0, h};
Point(10) = {xm + notch_width / 2, H, 0, h_fine};
Point(11) = {xm + notch_width / 2, H - notch_depth, 0, h_fine};
Point(12) = {xm - notch_width / 2, H - notch_depth, 0, h_fine};
Point(13) = {xm - notch_width / 2, H, 0, h_fine};
Point(14) = {xm - a_inner + plate / 2, H, 0, h};
Point(15) = {xm - a_inner - plate / 2, H, 0, h};
Point(16) = {0, H, 0, h};

Line(1) = {1, 2};
Line(2) = {2, 3};     // support_outer
Line(3) = {3, 4};
Line(4) = {4, 5};     // support_inner
Line(5) = {5, 6};
Line(6) = {6, 7};     // right end
Line(7) = {7, 8};
Line(8) = {8, 9};     // load_outer
Line(9) = {9, 10};
Line(10) = {10, 11};  // notch, right face
Line(11) = {11, 12};  // notch, bottom
Line(12) = {12, 13};  // notch, left face
Line(13) = {13, 14};
Line(14) = {14, 15};  // load_inner
Line(15) = {15, 16};
Line(16) = {16, 1};   // left end

Curve Loop(1) = {1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16};
Plane Surface(1) = {1};

// Graded mesh: h_fine in the band |x - xm| < crack_zone / 2, growing to h over another
// crack_zone / 2 on either side (a smooth transition keeps element quality up).
Field[1] = Box;
Field[1].VIn = h_fine;
Field[1].VOut = h;
Field[1].XMin = xm - crack_zone / 2;
Field[1].XMax = xm + crack_zone / 2;
Field[1].YMin = -H;
Field[1].YMax = 2 * H;
Field[1].Thickness = crack_zone / 2;
Background Field = 1;

// Delaunay (5), not gmsh's default Frontal-Delaunay (6): the frontal algorithm fills the
// uniform crack zone with a nearly regular triangular lattice aligned with the faces (bond
// directions peaked at 0, 60 and 120 degrees, measured), which would carry the regular
// lattice's bias into the `mesh` DEM packing; Delaunay's edges are spread evenly over the
// orientations (tests/test_notched_beam.py checks the spread).
Mesh.Algorithm = 5;

Physical Curve("load_inner") = {14};
Physical Curve("load_outer") = {8};
Physical Curve("support_inner") = {4};
Physical Curve("support_outer") = {2};
Physical Curve("notch") = {10, 11, 12};
Physical Curve("left_end") = {16};
Physical Curve("right_end") = {6};
Physical Surface("domain") = {1};
