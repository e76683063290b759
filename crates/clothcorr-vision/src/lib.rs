//! What a robot sees of the cloth: a pinhole depth camera, visible point clouds, RGB renders and
//! image grids, and the covered area.
