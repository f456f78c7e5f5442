// The review's 2D map (Leaflet): the flight's tracks - ours, onboard and the GPS fixes - from GET
// /api/flights/{id}/track, and a marker on ours at the timeline's cursor. Tiles come from the station's
// setting (GET /api/review/map: WINGBEAT_MAP_TILES_URL, OpenStreetMap by default). When they cannot be loaded
// (no network) or none is configured, the tracks stay drawn on a plain background and a note says that the
// map tiles are unavailable: no error.
// Read from the page (tests/browser), on #review-map: ``data-state`` ("idle" | "loading" | "ready" | "empty"),
// ``data-tiles`` ("loading" | "ok" | "unavailable" | "none"), ``data-points`` (points per track, e.g.
// "ours:2000,onboard:2000,gps:430"), ``data-cursor-t`` and ``data-marker-lat`` / ``data-marker-lon`` (where the
// marker is).

import L from "leaflet";
import "leaflet/dist/leaflet.css";
import { problemText } from "./api";
import { ONBOARD, OURS, PALETTE } from "./plots";
import { type FlightMapTracks, type MapConfig, type MapTrack, fetchMapConfig, fetchTracks } from "./reviewapi";

const COLORS = { ours: OURS, onboard: ONBOARD, gps: PALETTE[2] } as const;
const LABELS = { ours: "ours", onboard: "onboard", gps: "GPS fixes" } as const;
const OFFLINE_NOTE = "Map tiles unavailable (no network or the tile server cannot be reached): the track is shown on a plain background.";
const NO_TILES_NOTE = "No map tiles configured (WINGBEAT_MAP_TILES_URL is empty): the track is shown on a plain background.";

/** The index of the last of ``t`` (increasing) at or before ``x`` (0 when before the first). */
function indexAt(t: number[], x: number): number {
  let lo = 0;
  let hi = t.length - 1;
  while (lo < hi) {
    const mid = (lo + hi + 1) >> 1;
    if (t[mid] <= x) lo = mid;
    else hi = mid - 1;
  }
  return lo;
}

export class ReviewMap {
  private map: L.Map | null = null;
  private tiles: L.TileLayer | null = null;
  private readonly layers = L.layerGroup();
  private marker: L.CircleMarker | null = null;
  private config: Promise<MapConfig> | null = null;
  private track: MapTrack | null = null; // ours (else GPS): where the marker goes
  private opened = 0;
  private tileLoaded = false;

  constructor(private readonly el: HTMLElement, private readonly note: HTMLElement) {
    el.dataset.state = "idle";
  }

  /** Show flight ``id``'s tracks (run 0), the marker at its start. */
  async open(id: number): Promise<void> {
    const opened = ++this.opened;
    this.el.dataset.state = "loading";
    this.layers.clearLayers();
    this.marker = null;
    this.track = null;
    try {
      this.config ??= fetchMapConfig();
      const [config, tracks] = await Promise.all([this.config, fetchTracks(id)]);
      if (opened !== this.opened) return;
      this.ensureMap(config);
      this.draw(tracks);
    } catch (e) {
      if (opened !== this.opened) return;
      this.el.dataset.state = "empty";
      this.setNote(`no map: ${problemText(e)}`, "error");
    }
  }

  /** Leaving the flight: nothing drawn. */
  close(): void {
    this.opened++;
    this.layers.clearLayers();
    this.marker = null;
    this.track = null;
    this.el.dataset.state = "idle";
  }

  /** The marker at ``t`` (s, log time): ours' sample at or before it. */
  setCursor(t: number): void {
    this.el.dataset.cursorT = String(t);
    const tr = this.track;
    if (!tr || !tr.t.length || !this.marker) return;
    const i = indexAt(tr.t, t);
    this.marker.setLatLng([tr.lat[i], tr.lon[i]]);
    this.el.dataset.markerLat = String(tr.lat[i]);
    this.el.dataset.markerLon = String(tr.lon[i]);
  }

  private ensureMap(config: MapConfig): void {
    if (this.map) return;
    this.map = L.map(this.el, { zoomControl: true, attributionControl: true, preferCanvas: true });
    this.layers.addTo(this.map);
    if (config.tiles_url) {
      this.el.dataset.tiles = "loading";
      this.tiles = L.tileLayer(config.tiles_url, { attribution: config.attribution, maxZoom: 19, crossOrigin: false });
      this.tiles.on("tileload", () => {
        this.tileLoaded = true;
        this.el.dataset.tiles = "ok";
        this.el.classList.remove("review-map-plain");
        if (this.note.dataset.kind === "tiles") this.setNote("", "");
      });
      this.tiles.on("tileerror", () => {
        if (this.tileLoaded) return; // (some tiles of a loaded map missing: not the whole map)
        this.el.dataset.tiles = "unavailable";
        this.el.classList.add("review-map-plain");
        this.setNote(OFFLINE_NOTE, "tiles");
      });
      this.tiles.addTo(this.map);
    } else {
      this.el.dataset.tiles = "none";
      this.el.classList.add("review-map-plain");
      this.setNote(NO_TILES_NOTE, "tiles");
    }
    const legend = new L.Control({ position: "topright" });
    legend.onAdd = () => {
      const box = L.DomUtil.create("div", "review-map-legend");
      box.replaceChildren(...(Object.keys(COLORS) as (keyof typeof COLORS)[]).map((k) => {
        const row = document.createElement("div");
        const swatch = Object.assign(document.createElement("span"), { className: "swatch" });
        swatch.style.background = COLORS[k];
        row.append(swatch, LABELS[k]);
        return row;
      }));
      return box;
    };
    legend.addTo(this.map);
  }

  private draw(answer: FlightMapTracks): void {
    const map = this.map!;
    const points: string[] = [];
    const bounds = L.latLngBounds([]);
    for (const name of ["gps", "onboard", "ours"] as const) {
      const tr = answer.tracks[name];
      points.push(`${name}:${tr.t.length}`);
      if (!tr.t.length) continue;
      const latlngs = tr.lat.map((lat, i) => L.latLng(lat, tr.lon[i]));
      latlngs.forEach((p) => bounds.extend(p));
      if (name === "gps") {
        for (const p of latlngs) L.circleMarker(p, { radius: 2, color: COLORS.gps, weight: 1, fillOpacity: 0.8 }).addTo(this.layers);
      } else {
        L.polyline(latlngs, { color: COLORS[name], weight: name === "ours" ? 3 : 2, dashArray: name === "onboard" ? "6 4" : undefined })
          .addTo(this.layers);
      }
    }
    this.el.dataset.points = points.reverse().join(",");
    this.track = answer.tracks.ours.t.length ? answer.tracks.ours : answer.tracks.gps.t.length ? answer.tracks.gps : null;
    if (!this.track || !bounds.isValid()) {
      this.el.dataset.state = "empty";
      if (this.note.dataset.kind !== "tiles") this.setNote(answer.note ?? "no position to map", "info");
      map.setView([0, 0], 1);
      return;
    }
    map.invalidateSize();
    map.fitBounds(bounds, { padding: [16, 16], maxZoom: 18 });
    this.marker = L.circleMarker([this.track.lat[0], this.track.lon[0]], {
      radius: 7, color: "#000", weight: 2, fillColor: "#ffd400", fillOpacity: 1,
    }).addTo(this.layers);
    this.setCursor(this.track.t[0]);
    this.el.dataset.state = "ready";
  }

  private setNote(text: string, kind: string): void {
    this.note.textContent = text;
    this.note.dataset.kind = kind;
    this.note.hidden = !text;
  }
}
