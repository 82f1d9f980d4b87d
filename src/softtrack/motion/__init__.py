"""Reference motions: one npz clip format, validation, the teacher-embedded reference, windows."""
