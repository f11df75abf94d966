// sen.geo -- single-edge-notched square plate (Miehe, Hofacker & Welschinger 2010, IJNME 83:1273,
// sections 4.2-4.3; the standard phase-field verification): a unit square, side L, with a
// straight notch from the middle of the left edge to the centre. The notch is a slot of width
// notch_width with a flat root at x = L/2 (a zero-width slit would need duplicated nodes).
// Miehe's notch is a sharp crack: the slot must be narrow against the phase-field length l.
// The default 2.5 um is l/6 at l = 0.015 mm; at 10 um (2l/3) the shear crack leaves the root's
// corner about 6 degrees flatter (docs/phase-field.md has the notch-width study).
// The crack band is refined: element size h_fine in the box [band_x0, band_x1] x
// [band_y0, band_y1] (fractions of L), growing to h over band_grow outside it.
//   tension (Miehe 2010 fig. 7): band along the notch's line, y near L/2, x > L/2;
//   shear   (Miehe 2010 fig. 9): band below the notch toward the bottom right corner.
// Coordinates in metres, x in [0, L], y in [0, L].
// Physical groups: bottom, top, left (both pieces), right (curves), notch (its three faces),
// domain (surface).

DefineConstant[
  L = {1.0e-3, Name "Parameters/L side [m]"},
  notch_width = {2.5e-6, Name "Parameters/notch_width [m]"},
  h = {5.0e-5, Name "Parameters/h element size [m]"},
  h_fine = {7.5e-6, Name "Parameters/h_fine element size in the band [m]"},
  band_x0 = {0.45, Name "Parameters/band_x0 [L]"},
  band_x1 = {1.0, Name "Parameters/band_x1 [L]"},
  band_y0 = {0.45, Name "Parameters/band_y0 [L]"},
  band_y1 = {0.55, Name "Parameters/band_y1 [L]"},
  band_grow = {0.1, Name "Parameters/band_grow transition width [L]"}
];

If (notch_width <= 0 || notch_width >= L / 4)
  Error("sen.geo: need 0 < notch_width < L/4");
EndIf

yc = L / 2;
w2 = notch_width / 2;
Point(1) = {0, 0, 0, h};
Point(2) = {L, 0, 0, h};
Point(3) = {L, L, 0, h};
Point(4) = {0, L, 0, h};
Point(5) = {0, yc + w2, 0, h_fine};
Point(6) = {L / 2, yc + w2, 0, h_fine};
Point(7) = {L / 2, yc - w2, 0, h_fine};
Point(8) = {0, yc - w2, 0, h_fine};

Line(1) = {1, 2};   // bottom
Line(2) = {2, 3};   // right
Line(3) = {3, 4};   // top
Line(4) = {4, 5};   // left, upper piece
Line(5) = {5, 6};   // notch, upper face
Line(6) = {6, 7};   // notch root
Line(7) = {7, 8};   // notch, lower face
Line(8) = {8, 1};   // left, lower piece
Curve Loop(1) = {1, 2, 3, 4, 5, 6, 7, 8};
Plane Surface(1) = {1};

Field[1] = Box;
Field[1].VIn = h_fine;
Field[1].VOut = h;
Field[1].XMin = band_x0 * L;
Field[1].XMax = band_x1 * L;
Field[1].YMin = band_y0 * L;
Field[1].YMax = band_y1 * L;
Field[1].Thickness = band_grow * L;
Background Field = 1;
// Delaunay: no lattice-aligned triangles that would bias the crack direction
Mesh.Algorithm = 5;

Physical Curve("bottom") = {1};
Physical Curve("right") = {2};
Physical Curve("top") = {3};
Physical Curve("left") = {4, 8};
Physical Curve("notch") = {5, 6, 7};
Physical Surface("domain") = {1};
