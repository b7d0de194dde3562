-- wrk script of bench/load/read_ratios.py: GET each path of the file READ_PATHS in turn (one
-- path a line), the same sequence against the API, the baseline and the anchor (wrk's own
-- "Non-2xx" line counts the failures).

local n_threads = 0
local paths = {}
local i = 0

function setup(thread)
  n_threads = n_threads + 1
  thread:set("id", n_threads)
end

function init(args)
  for line in io.lines(os.getenv("READ_PATHS")) do
    paths[#paths + 1] = line
  end
  i = id * 7919 % #paths
end

function request()
  i = i % #paths + 1
  return wrk.format("GET", paths[i])
end
