# The live loop in containers (docs/deploy.md): compose.yaml's services with the sim as the live robot, as
# `occ4m run` starts them as local processes. From the repository root:
#
#   docker-compose -f compose.yaml -f deploy/compose.live.yaml up -d
#   occ4m run --join --router tcp/127.0.0.1:7447        # one JSON object when the episode is done
#
# OCC4M_SIM_TASK / OCC4M_SIM_SEED pick the episode; OCC4M_SIM_ARGS are the robot's own flags (default
# --lockstep; "--camera-hz 15" runs it free, "--lockstep --allow-perturb" declares sim/perturb). An episode
# that needs its memory config or its places (`occ4m run` writes them for covers and bins) puts the files in
# OCC4M_CONFIG_DIR, mounted at /config, and names them in OCC4M_MEMORY_ARGS ("--config /config/m.json") and
# OCC4M_PLANNER_ARGS ("--places /config/p.json"); OCC4M_HEIGHTS reaches perception (JSON label -> metres).
version: "3.8"

x-config: &config
  - ${OCC4M_CONFIG_DIR:-./deploy}:/config:ro

services:
  memory:
    command: occ4m serve memory ${OCC4M_MEMORY_ARGS:-}
    environment:
      # crash-safe memory: OCC4M_MEMORY_JOURNAL=/journal/memory.sqlite journals every accepted frame on the
      # `journal` volume and replays it when the container starts again (`down -v` forgets it)
      OCC4M_MEMORY_JOURNAL: ${OCC4M_MEMORY_JOURNAL:-}
    volumes:
      - ${OCC4M_CONFIG_DIR:-./deploy}:/config:ro
      - journal:/journal

  perception:
    environment:
      OCC4M_HEIGHTS: ${OCC4M_HEIGHTS:-}

  planner:
    command: occ4m serve planner ${OCC4M_PLANNER_ARGS:-}
    volumes: *config

  executor:
    environment:
      # an executor restarted mid-plan (`docker kill` + `start`) resumes the plan it was following at the step
      # it was on: the plan state lives on the `executor-state` volume (docs/DESIGN.md, ExecutorStatus; an
      # empty value turns it off)
      OCC4M_EXECUTOR_STATE_DIR: ${OCC4M_EXECUTOR_STATE_DIR-/state}
    volumes:
      - executor-state:/state

  sim:
    command: occ4m serve sim --live --task ${OCC4M_SIM_TASK:-T1} --seed ${OCC4M_SIM_SEED:-0} ${OCC4M_SIM_ARGS:---lockstep}

volumes:
  journal:
  executor-state:
