-- wrk script of bench/load/reads.py: GET /v1/segments?bbox=... over a random window of the
-- seeded street grid (READ_SPAN_DEG square, inside READ_EXTENT_DEG from 7.0E 43.0N), with or
-- without profiles (READ_PROFILE).

local here = debug.getinfo(1, "S").source:match("^@(.*/)") or "./"
local report = dofile(here .. "report.lua")
local threads = {}
counts = {}

function setup(thread)
  thread:set("id", #threads + 1)
  table.insert(threads, thread)
end

local span, extent, profile

function init(args)
  span = tonumber(os.getenv("READ_SPAN_DEG"))
  extent = tonumber(os.getenv("READ_EXTENT_DEG"))
  profile = os.getenv("READ_PROFILE") or "false"
  math.randomseed(1000 + id)
end

function request()
  local lon = 7.0 + math.random() * (extent - span)
  local lat = 43.0 + math.random() * (extent - span)
  local path = string.format(
    "/v1/segments?bbox=%.6f,%.6f,%.6f,%.6f&limit=1000&profile=%s",
    lon, lat, lon + span, lat + span, profile
  )
  return wrk.format("GET", path)
end

function response(status, headers, body)
  local key = tostring(status)
  counts[key] = (counts[key] or 0) + 1
  if status == 200 then
    local n = tonumber(body:match('"numberReturned":(%d+)'))
    if n then
      counts["features"] = (counts["features"] or 0) + n
    end
  end
end

function done(summary, latency, requests)
  report.print_counts(threads)
end
