"""OCC4M sim: ManiSkill3 task suite T1-T6, mobile Panda, record/replay"""
