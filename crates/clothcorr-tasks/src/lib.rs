//! Goal generators, named benchmark suites, metrics (particle distance, coverage, NI) and
//! datasets on disk.
