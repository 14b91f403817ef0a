"""Learned classifiers over recorded last-mile episodes (HIL-SERL's two): the stage classifier over the
global observer and the success classifier over the wrist views and F/T. See README.md."""
