//! Closest distance between convex shapes and their time of impact under sweeps (to be written).
