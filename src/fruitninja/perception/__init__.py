"""Perception: an RGB-D camera in the dojo, fruit detectors and a ballistic tracker."""
