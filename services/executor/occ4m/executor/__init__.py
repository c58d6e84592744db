"""OCC4M executor: target binding, cue reprojection, base control and skills"""
