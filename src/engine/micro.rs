//! Microscopic point-robot engine (MODEL.md §7): work in progress.
