// The dashboard's views by the address's hash, so that each has its own URL that a reload or a pasted link
// opens: "" or "#/" the live view, "#/flights" the flight list, "#/flights/<id>" one flight's review.

export type Route = { view: "live" } | { view: "flights" } | { view: "flight"; id: number };

/** The route of a location hash; an unknown hash is the live view. */
export function parseRoute(hash: string): Route {
  const path = hash.replace(/^#/, "").replace(/\/+$/, "");
  if (path === "/flights") return { view: "flights" };
  const m = /^\/flights\/(\d+)$/.exec(path);
  if (m) return { view: "flight", id: Number(m[1]) };
  return { view: "live" };
}

export function routeHash(route: Route): string {
  return route.view === "live" ? "#/" : route.view === "flights" ? "#/flights" : `#/flights/${route.id}`;
}

/** Call ``show`` with the current route now and after every change of the hash. */
export function followRoute(show: (route: Route) => void): void {
  window.addEventListener("hashchange", () => show(parseRoute(location.hash)));
  show(parseRoute(location.hash));
}
