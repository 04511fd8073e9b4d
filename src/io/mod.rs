//! Input and output: extended XYZ configurations and numpy `.npy` arrays.
