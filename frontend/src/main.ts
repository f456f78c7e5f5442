// The Wingbeat dashboard: one reconnecting telemetry socket (of the picked vehicle) feeds the panels,
// the replay controls, the commands, parameters and calibration panels and the live plots; the link form drives POST/DELETE /api/links. The 3D scene is
// viser's own page in an iframe (/viser/). The API token comes with the URL the server printed (./token.ts).
// The "Flights" view (./flights.ts) shares the page: the hash picks the view (./router.ts); the live one
// keeps running while hidden.

import "./style.css";
import { connectLink, disconnectLink, fetchHistory, problemText } from "./api";
import { CalibrationWizard } from "./calibration";
import { DashboardCharts } from "./charts";
import { CommandsPanel } from "./commands";
import { ParamsPanel } from "./params";
import { byId } from "./dom";
import { FlightsView } from "./flights";
import { ReplayPanel } from "./replay";
import { followRoute, type Route } from "./router";
import { TelemetrySocket } from "./socket";
import { adoptToken, saveToken } from "./token";
import type { TelemetryFrame } from "./types";
import { VehiclePicker } from "./vehicles";
import { renderLink, renderSocketState, renderVehicle } from "./view";

const HISTORY_SEED_S = 60; // s of history plotted after a (re)connect

const adopted = adoptToken();
const token = byId<HTMLInputElement>("api-token");
token.value = adopted.token;
token.addEventListener("change", () => saveToken(token.value));
if (adopted.fresh) reloadSceneIfRefused();

/** The scene's iframe started loading before the viewing cookie was set: a private station refused it
 * (a problem body instead of viser's page); load it again, now with the cookie. */
function reloadSceneIfRefused(): void {
  const scene = byId<HTMLIFrameElement>("scene");
  const check = () => {
    if (scene.contentDocument?.contentType === "application/problem+json") {
      scene.setAttribute("src", scene.getAttribute("src") ?? "/viser/"); // setting src loads it again
    }
  };
  const doc = scene.contentDocument;
  if (doc && doc.URL !== "about:blank" && doc.readyState === "complete") check();
  else scene.addEventListener("load", check, { once: true });
}
const charts = new DashboardCharts();
const replay = new ReplayPanel(() => token.value);
const commands = new CommandsPanel(() => token.value);
const params = new ParamsPanel(() => token.value);
const calibration = new CalibrationWizard(() => token.value);

function onFrame(frame: TelemetryFrame): void {
  renderLink(frame);
  renderVehicle(frame.vehicle);
  replay.render(frame.link);
  commands.render(frame);
  params.render(frame);
  calibration.render(frame);
  picker.render(frame.vehicles ?? []);
  if (frame.vehicle) charts.pushFrame(frame.vehicle);
}

const socket = new TelemetrySocket({
  onFrame,
  onState: renderSocketState,
  onOpen: () => void seed(),
});

const picker = new VehiclePicker(byId<HTMLSelectElement>("vehicle-select"), (sysid) => {
  charts.clear();
  socket.selectVehicle(sysid);
});

/** Fill the plots from the server's history of the streamed vehicle (after a (re)connect). */
async function seed(): Promise<void> {
  try {
    const h = await fetchHistory(HISTORY_SEED_S, socket.vehicle);
    if (h) {
      charts.clear(); // the history covers the frames that came in while it was fetched
      charts.pushHistory(h);
    }
  } catch (e) {
    console.warn("history seed failed; the live frames fill the plots:", e);
  }
}

function setupLinkForm(): void {
  const form = byId<HTMLFormElement>("link-form");
  const url = byId<HTMLInputElement>("link-url");
  const error = byId("link-error");
  const run = async (action: () => Promise<unknown>, done: string) => {
    error.textContent = "";
    error.dataset.kind = "";
    try {
      await action();
      error.textContent = done;
      error.dataset.kind = "ok";
    } catch (e) {
      error.textContent = problemText(e);
      error.dataset.kind = "error";
    }
  };
  form.addEventListener("submit", (ev) => {
    ev.preventDefault();
    void run(() => connectLink(url.value.trim(), token.value), `connected ${url.value.trim()}`);
  });
  byId("link-disconnect").addEventListener("click", () => void run(() => disconnectLink(token.value), "disconnected"));
}

/** Show the view ``route`` names; its nav link is marked current. */
function showView(route: Route): void {
  byId("live-view").hidden = route.view !== "live";
  flights.show(route);
  const live = route.view === "live";
  byId("nav-live").toggleAttribute("aria-current", live);
  byId("nav-flights").toggleAttribute("aria-current", !live);
}

const flights = new FlightsView(() => token.value);
setupLinkForm();
socket.start();
followRoute(showView);
