//! Image pair selection, mirroring hloc's pairs_from_* modules.
