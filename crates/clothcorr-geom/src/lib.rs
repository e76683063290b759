//! Geometry shared by the clothcorr crates: rigid transforms, Kabsch fits, RANSAC alignment,
//! nearest neighbours, farthest point sampling, ball query and Gaussian heatmaps.
