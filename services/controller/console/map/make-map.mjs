// Writes ../us-states.svg, the console's map, from us-atlas (the US Census Bureau's
// cartographic boundaries, already projected to Albers USA at 975 x 610). Run it only
// to change the map: `npm ci && node make-map.mjs` here. The SVG is committed, so
// neither the build nor the console needs Node or the network.
import { readFileSync, writeFileSync } from "node:fs";
import { feature, mesh } from "topojson-client";
import { presimplify, simplify } from "topojson-simplify";
import { geoPath } from "d3-geo";

const USPS = {
  "01": "AL", "02": "AK", "04": "AZ", "05": "AR", "06": "CA", "08": "CO", "09": "CT",
  "10": "DE", "11": "DC", "12": "FL", "13": "GA", "15": "HI", "16": "ID", "17": "IL",
  "18": "IN", "19": "IA", "20": "KS", "21": "KY", "22": "LA", "23": "ME", "24": "MD",
  "25": "MA", "26": "MI", "27": "MN", "28": "MS", "29": "MO", "30": "MT", "31": "NE",
  "32": "NV", "33": "NH", "34": "NJ", "35": "NM", "36": "NY", "37": "NC", "38": "ND",
  "39": "OH", "40": "OK", "41": "OR", "42": "PA", "44": "RI", "45": "SC", "46": "SD",
  "47": "TN", "48": "TX", "49": "UT", "50": "VT", "51": "VA", "53": "WA", "54": "WV",
  "55": "WI", "56": "WY",
};

// States too small to click on the map also get a labelled square off the east coast.
const BOXES = ["VT", "NH", "MA", "RI", "CT", "NJ", "DE", "MD", "DC"];

const atlas = JSON.parse(
  readFileSync(new URL("./node_modules/us-atlas/states-albers-10m.json", import.meta.url)),
);
// One square pixel of area keeps every state's outline recognisable at a third of the size.
const topology = simplify(presimplify(atlas), 1);
const path = geoPath();
const round = (d) => d.replace(/(\d+\.\d)\d+/g, "$1");
const states = feature(topology, topology.objects.states).features
  .map((f) => ({ code: USPS[f.id], name: f.properties.name, d: round(path(f)) }))
  .sort((a, b) => a.code.localeCompare(b.code));
if (states.length !== 51 || states.some((s) => !s.code)) {
  throw new Error(`expected the 50 states and DC, got ${states.length}`);
}
const borders = round(path(mesh(topology, topology.objects.states, (a, b) => a !== b)));

const lines = [
  `<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 1040 610" role="img" aria-label="Map of the US states">`,
  `<!-- From us-atlas 3 (https://github.com/topojson/us-atlas), Copyright 2013-2019 Michael Bostock, ISC licence; the US Census Bureau's cartographic boundary files. -->`,
];
for (const s of states) {
  lines.push(`<path class="state" data-state="${s.code}" d="${s.d}"><title>${s.name}</title></path>`);
}
lines.push(`<path class="borders" d="${borders}"/>`);
BOXES.forEach((code, i) => {
  const y = 150 + i * 30;
  lines.push(
    `<g class="box" data-state="${code}"><rect class="state" data-state="${code}" x="975" y="${y}" width="40" height="24" rx="3"/>` +
      `<text x="995" y="${y + 16}">${code}</text></g>`,
  );
});
lines.push(`</svg>`, ``);
writeFileSync(new URL("../us-states.svg", import.meta.url), lines.join("\n"));
console.log(`wrote ${states.length} states`);
