"""Trail geometry in the robot frame, pure numpy (no TorchRL): the camera model, polylines, the centerline
extractor, the fork decider and the trail map."""
