//! tfgrasp-quantize library.
