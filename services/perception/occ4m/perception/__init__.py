"""OCC4M perception: text-prompted detectors and pixel-to-world back-projection"""
