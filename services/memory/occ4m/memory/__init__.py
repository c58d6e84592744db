"""OCC4M memory: persistent world-frame object tracks, relations and the JSON object history"""
