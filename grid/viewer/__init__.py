"""The Rerun views of a run: entity catalogue, colour maps, the blueprint and
the live view that follows a running grid."""
