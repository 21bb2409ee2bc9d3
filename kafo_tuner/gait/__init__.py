"""Walking without solving anything: the knee trajectory, crutch patterns, the patient's own walk, the clinical measures."""
