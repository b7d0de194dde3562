-- wrk script of bench/load/read_ratios.py: GET each path of the file READ_PATHS in turn (one
-- path a line), the same sequence against the API and against its anchor.

local threads = {}
counts = {}
local paths = {}
local i = 0

function setup(thread)
  thread:set("id", #threads + 1)
  table.insert(threads, thread)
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

function response(status, headers, body)
  local key = tostring(status)
  counts[key] = (counts[key] or 0) + 1
end

function done(summary, latency, requests)
  local total = {}
  for _, t in ipairs(threads) do
    for k, v in pairs(t:get("counts")) do
      total[k] = (total[k] or 0) + v
    end
  end
  local parts = {}
  for k, v in pairs(total) do
    parts[#parts + 1] = string.format('"%s": %d', k, v)
  end
  io.write("RESULT {" .. table.concat(parts, ", ") .. "}\n")
end
