"""OCC4M planner: goal + memory -> skill plan (rules, Gemini, OpenAI-compatible)"""
