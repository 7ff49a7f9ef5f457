//! Independent plan validator (to be written).
