-- Shared by the wrk scripts of bench/load: done() adds up the per-thread `counts` tables
-- (status code or other key -> number) and prints them as the one JSON line, starting with
-- RESULT, that common.run_wrk reads.
--
-- A script loads it by its own folder:
--   local here = debug.getinfo(1, "S").source:match("^@(.*/)") or "./"
--   local report = dofile(here .. "report.lua")

local report = {}

function report.print_counts(threads)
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

return report
